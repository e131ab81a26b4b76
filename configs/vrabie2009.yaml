# Example 1 of Vrabie & Lewis (2009) (as OpenControl's examples/vrabie2009.py), learned with
# NO probing noise: Bellman-error extrapolation [24] at 30 points of |x_i| ≤ 1, as
# vl2010_nonlinear_extrapolation.yaml. Known answer V* = 0.5 x1² + x2², i.e. W = [0.5, 0, 1]
# on [x1², x1x2, x2²]; u* = −x2 sin x1.
name: vrabie2009
duration: 30.0
plant: {kind: vrabie2009, x0: [1.0, 1.0]}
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
