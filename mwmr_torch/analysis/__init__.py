"""Numbers computed from runs and problems: rollout metrics (:mod:`.metrics`), the paper's
diagnostics (excitation, Theorem 1's gain conditions, the LQR reference run)
(:mod:`.diagnostics`) and offline least-squares policy iteration (:mod:`.policy_iteration`).
The optima runs are scored against are a layer below the engine, in :mod:`mwmr_torch.optimal`."""
