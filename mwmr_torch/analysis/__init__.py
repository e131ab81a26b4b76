"""Numbers computed from runs and problems: rollout metrics (:mod:`.metrics`), the paper's
diagnostics (excitation, Theorem 1's gain conditions, the LQR reference run)
(:mod:`.diagnostics`), offline least-squares policy iteration (:mod:`.policy_iteration`), and
known optima V*, u* of regulation problems with the HJB residual (:mod:`.optimum`), and the
computed optimum J*_T(x0) by direct shooting where none is known (:mod:`.direct`)."""
