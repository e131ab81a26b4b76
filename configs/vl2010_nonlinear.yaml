# The nonlinear example of Vamvoudakis & Lewis (2010), Sec. 6.2, learned with the
# paper's laws (29) and (34). Known answer: V* = 0.5 x1² + x2², i.e. W = [0.5, 0, 1]
# on the basis [x1², x1x2, x2²].
name: vl2010_nonlinear
duration: 100.0
plant: {kind: vl2010, x0: [1.0, 1.0]}
task: {kind: regulation}
cost: {Q: 1.0, R: 1.0, discount: 0.0, lambda_m: {kind: none}}
basis: {kind: polynomial, degrees: [2]}
critic: {law: normalized_ls, W0: 1.0, Gamma0: 10.0, eta_c: 10.0, beta: 0.001, nu: 1.0}
actor: {law: modified, W0: 1.0, eta_a1: 5.0, eta_a2: 0.0, eta_a: 0.0}
probing: {kind: paper, scale: 1.0, until: 80.0}
solver: {method: dopri5, rtol: 1.0e-8, atol: 1.0e-10}
logging: {every: 0.1}
