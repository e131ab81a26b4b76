# A deep basis on the task of optimal_q1.yaml (docs/RESEARCH.md): everything as there but the basis,
# every e_i e_j (21) times (1, x_r, h(x_r)) with h a random tanh network of x_r (6 features, one
# hidden layer of 16; fixed): 21·13 = 273 terms. The skip connection (x_r itself among the
# features) matters: random features alone do not span the coefficients linear in x_r that
# the value needs (ratio 5.8 without it).
name: optimal_q1_deep
duration: 150.0
plant:
  kind: mecanum3
  slip: 0.1
  x0: [1.8, 1.6, 1.4, 0.0, 0.0, 0.0]
task:
  kind: tracking
  reference: {kind: harmonic, amplitude: [0.5, 1.0, 1.0], omega: [2.0, 1.0, 0.5], phase: [0.0, 0.0, 0.0]}
cost:
  Q: 1.0
  R: 1.0
  discount: 0.0
  lambda_m: {kind: none}
basis:
  kind: quadratic_mlp
  size: 6
  widths: [16]
  activation: tanh
  linear: true
critic:
  law: normalized_ls
  W0: &pd {P: [[10, 0, 0, 1, 0, 0], [0, 10, 0, 0, 1, 0], [0, 0, 10, 0, 0, 1],
               [1, 0, 0, 1, 0, 0], [0, 1, 0, 0, 1, 0], [0, 0, 1, 0, 0, 1]]}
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
