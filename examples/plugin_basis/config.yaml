# Your own basis on Example 1 of Vrabie & Lewis (2009) (configs/vrabie2009.yaml): V* = 0.5x1² + x2²,
# which the Chebyshev products of z/2 hold as 1.0·T2(x1/2) + 2.0·T2(x2/2) + a constant
# (T2(x) = 2x² − 1): the critic learns exactly these two weights and zeros for the other 12.
# The basis is chebyshev.py beside this file, named as module:Name; its parameters (degree, scale)
# are the class's keyword arguments, written in the section as a built-in's are. Learned with Bellman-error extrapolation at 30 points and no probing.
name: plugin_basis
duration: 30.0
plant: {kind: vrabie2009, x0: [1.0, 1.0]}
task: {kind: regulation}
cost: {Q: 1.0, R: 1.0, discount: 0.0, lambda_m: {kind: none}}
basis:
  kind: chebyshev:TensorChebyshev
  degree: 4
  scale: 2.0   # |x| ≤ 1 at half the polynomials' domain (scale 1: T4' = 16 at the edge, stiff)
critic:
  law: normalized_ls
  W0: {P: 1.0}        # V0 = x1² + x2², fitted by least squares on the basis (the quadratic start)
  Gamma0: 10.0
  eta_c: 10.0
  beta: 0.1
  nu: 1.0
  extrapolation: {points: 30, sampler: box, box: 1.0, eta_c2: 50.0, resample: false}
actor: {law: modified, W0: {P: 1.0}, eta_a1: 5.0, eta_a2: 0.0, eta_a: 0.0}
probing: {kind: none}
solver: {method: dopri5, rtol: 1.0e-8, atol: 1.0e-10}
logging: {every: 0.1}
