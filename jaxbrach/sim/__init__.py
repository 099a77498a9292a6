"""Layer 3: rollouts. Settings and state (``config``), disturbances, one step as named stages
(``stages``: integrate, detect, reset, account, record) and the scanned, batched rollout."""
