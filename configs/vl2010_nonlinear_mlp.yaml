# vl2010_nonlinear with an MLP basis: φ = (h(x) − h(0))², h an MLP 2 → 32 (tanh) → 16,
# its hidden layers trained on the squared Bellman error (5 Adam steps of lr 0.003 every
# simulated second) while Ŵc, Ŵa follow (29), (34); no probing noise, Bellman-error
# extrapolation at 30 points of |x_i| ≤ 1 (as vl2010_nonlinear_extrapolation.yaml).
# Measured: V̂ within 1.1 % of V* = 0.5x1² + x2² (relative L2 over a 41×41 grid of
# [−1, 1]²) after 30 s; 1.9 % with the hidden layers fixed (basis.train.lr=0).
name: vl2010_nonlinear_mlp
duration: 30.0
plant: {kind: vl2010, x0: [1.0, 1.0]}
task: {kind: regulation}
cost: {Q: 1.0, R: 1.0, discount: 0.0, lambda_m: {kind: none}}
basis:
  kind: mlp
  widths: [32]
  size: 16
  activation: tanh
  train: {lr: 0.003, every: 1.0, optimizer: adam, steps: 5}
critic:
  law: normalized_ls
  W0: 1.0
  Gamma0: 10.0
  eta_c: 10.0
  beta: 0.1
  nu: 1.0
  extrapolation: {points: 30, sampler: box, box: 1.0, eta_c2: 50.0, resample: false}
actor: {law: modified, W0: 1.0, eta_a1: 5.0, eta_a2: 0.0, eta_a: 0.0}
probing: {kind: none}
solver: {method: dopri5, rtol: 1.0e-8, atol: 1.0e-10}
logging: {every: 0.1}
