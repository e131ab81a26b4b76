# The converse-HJB oscillator (Primbs 1999): running cost x2² + u², V* = x1²(π/2 + atan 5x1)
# + x2², u* = −3x2 — not a polynomial. Open-loop unstable (+4x2): the start V₀ = x1² + 0.5x2²
# gives u = −1.5x2, which stabilizes (closed loop x2-coefficient 4 − 4.5 < 0). No probing:
# Bellman-error extrapolation at 30 points of |x_i| ≤ 1.
name: oscillator
duration: 30.0
plant: {kind: oscillator, x0: [1.0, 1.0]}
task: {kind: regulation}
cost: {Q: [0.0, 1.0], R: 1.0, discount: 0.0, lambda_m: {kind: none}}
basis: {kind: polynomial, degrees: [2]}
critic:
  law: normalized_ls
  W0: {P: [[1.0, 0.0], [0.0, 0.5]]}
  Gamma0: 10.0
  eta_c: 10.0
  beta: 0.1
  nu: 1.0
  extrapolation: {points: 30, sampler: box, box: 1.0, eta_c2: 50.0, resample: false}
actor: {law: modified, W0: {P: [[1.0, 0.0], [0.0, 0.5]]}, eta_a1: 5.0, eta_a2: 0.0, eta_a: 0.0}
probing: {kind: none}
solver: {method: dopri5, rtol: 1.0e-8, atol: 1.0e-10}
logging: {every: 0.1}
