"""Numbers computed from runs: rollout metrics (:mod:`.metrics`) and the paper's diagnostics
(excitation, Theorem 1's gain conditions, the LQR reference run) (:mod:`.diagnostics`)."""
