"""Layer 6: figures and animations of rollouts and studies (matplotlib, written atomically)."""
