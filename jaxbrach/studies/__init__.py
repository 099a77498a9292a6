"""Layer 5: studies over many rollouts. Monte Carlo, the robustness scorecard and sensitivities."""
