# vl2010_nonlinear learned with NO probing noise: Bellman-error extrapolation [24] at 30
# points of the box |x_i| ≤ 1 supplies the excitation. Known answer W = [0.5, 0, 1].
# Forgetting β = 0.1 (vs 0.001 with probing): the least-squares memory must forget the
# Bellman equations of earlier policies, or it converges slowly (measured: 16 % after 30 s
# with β = 0.001 and ηc2 = 1, 3e-10 after 20 s with this file).
name: vl2010_nonlinear_extrapolation
duration: 30.0
plant: {kind: vl2010, x0: [1.0, 1.0]}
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
