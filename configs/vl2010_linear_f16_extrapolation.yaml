# The F-16 example of vl2010_linear_f16.yaml learned with NO probing noise: Bellman-error
# extrapolation [24] at 30 points of the box |x_i| ≤ 1. Known answer: the Riccati weights.
# ηc = 10 (not 50) and β = 0.1: with ηc·β = 5 the forgetting outgrows what the points
# teach and Γ blows up (measured: step-size underflow at t = 7.3 s).
name: vl2010_linear_f16_extrapolation
duration: 30.0
plant:
  kind: linear
  A: [[-1.01887, 0.90506, -0.00215], [0.82225, -1.07741, -0.17555], [0.0, 0.0, -1.0]]
  B: [0.0, 0.0, 1.0]
  x0: [1.0, 1.0, 1.0]
task: {kind: regulation}
cost: {Q: 1.0, R: 1.0, discount: 0.0, lambda_m: {kind: none}}
basis: {kind: polynomial, degrees: [2]}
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
