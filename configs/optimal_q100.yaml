# Learning the optimum of the flagship (docs/RESEARCH.md): the paper's robot with slip ρ = +0.1,
# its reference and initial state, 150 s, cost Q = 100·I6, R = I3, no discount, no λ_M
# (optimal_q1.yaml with the weight on the error 100 times larger; everything else as there).
# Not the paper's learner; every choice below is named:
#   - basis: every e_i e_j (21 terms) times (1, q_r, v_r): 147 terms. The heading error rotates
#     the feed-forward torque, (R(e_θ) − I)·ḡτ_r, so the value's θ–xy terms depend on where the
#     reference is; the 21 constant terms alone cannot hold it and the x–y gains collapse.
#   - W0: a PD law's value (100 on e_q², 5 on e_v², 20 on e_q·e_v), admissible, NOT the LQR's.
#   - the critic learns from Bellman-error extrapolation alone (ηc = 0): 30 points with
#     |e_i| ≤ 0.05 (nearly linear there) at reference states drawn from the whole run (orbit);
#     least squares without normalization (ν = 0) and with the points' own forgetting
#     β₂ = 0.02 (rate ηc2·β₂ = 0.2/s; (29)'s βΓ is scaled by ηc and vanishes here).
#   - the actor follows the critic twice as slowly (ηa1 = 0.1/s), no probing.
# `mwmr-torch evaluate RUN_DIR` then rolls the final actor out frozen against the LQR.
name: optimal_q100
duration: 150.0
plant:
  kind: mecanum3
  slip: 0.1
  x0: [1.8, 1.6, 1.4, 0.0, 0.0, 0.0]
task:
  kind: tracking
  reference: {kind: harmonic, amplitude: [0.5, 1.0, 1.0], omega: [2.0, 1.0, 0.5], phase: [0.0, 0.0, 0.0]}
cost:
  Q: 100.0
  R: 1.0
  discount: 0.0
  lambda_m: {kind: none}
basis:
  kind: polynomial
  degrees: [2]
  coords: [0, 1, 2, 3, 4, 5]                              # e_i e_j, i ≤ j
  times: {degrees: [0, 1], coords: [6, 7, 8, 9, 10, 11]}  # × (1, q_r, v_r)
critic:
  law: normalized_ls
  W0: &pd {P: [[100, 0, 0, 10, 0, 0], [0, 100, 0, 0, 10, 0], [0, 0, 100, 0, 0, 10],
               [10, 0, 0, 5, 0, 0], [0, 10, 0, 0, 5, 0], [0, 0, 10, 0, 0, 5]]}
  Gamma0: 1.0e4
  eta_c: 0.0
  beta: 0.0
  nu: 0.0
  extrapolation: {points: 30, sampler: orbit, box: 0.05, eta_c2: 10.0, resample: true, forgetting: 0.02}
actor:
  law: modified
  W0: *pd
  eta_a1: 0.1
  eta_a2: 0.0
  eta_a: 0.0
probing: {kind: none}
solver: {method: dopri5, rtol: 1.0e-6, atol: 1.0e-8}
logging: {every: 0.1}
