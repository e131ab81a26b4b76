# The F-16 short-period example of Vamvoudakis & Lewis (2010), Sec. 6.1:
# ẋ = A x + B u, Q = I, R = 1. Known answer: V* = xᵀPx with P the Riccati solution,
# i.e. W = [P11, 2P12, 2P13, P22, 2P23, P33] on [x1², x1x2, x1x3, x2², x2x3, x3²].
# Laws: (29) + (34). Probing: a sum of ten sines at scale 5 (x1 and x2 are reached only
# through the weak x3 → x2 coupling: at scale 1 and ηc = 10, Ŵ(x1x2) stays ~30 % low after
# 100 s; the paper's scalar N(t) alone is not rich enough either).
name: vl2010_linear_f16
duration: 100.0
plant:
  kind: linear
  A: [[-1.01887, 0.90506, -0.00215], [0.82225, -1.07741, -0.17555], [0.0, 0.0, -1.0]]
  B: [0.0, 0.0, 1.0]
  x0: [1.0, 1.0, 1.0]
task: {kind: regulation}
cost: {Q: 1.0, R: 1.0, discount: 0.0, lambda_m: {kind: none}}
basis: {kind: polynomial, degrees: [2]}
critic: {law: normalized_ls, W0: 1.0, Gamma0: 10.0, eta_c: 50.0, beta: 0.001, nu: 1.0}
actor: {law: modified, W0: 1.0, eta_a1: 5.0, eta_a2: 0.0, eta_a: 0.0}
probing:
  kind: sines
  scale: 5.0
  until: 80.0
  amplitudes: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
  frequencies: [0.3, 0.7, 1.1, 1.7, 2.3, 3.1, 4.3, 5.9, 7.3, 9.7]
solver: {method: dopri5, rtol: 1.0e-8, atol: 1.0e-10}
logging: {every: 0.1}
