# A plant and a basis from the files beside this config, named as module:Name.
# Known answer: V* = xᵀPx with P the Riccati solution, so W* = (P11, 2·P12, P22).
name: plugin_lqr
duration: 8.0
plant:
  kind: my_plant:DampedDoubleIntegrator
  params: {k: 1.0, c: 0.5, b: 1.0}
  x0: [1.0, -0.5]
task: {kind: regulation}
cost: {Q: 1.0, R: 1.0}
basis: {kind: my_basis:Quadratic}
critic:
  law: normalized_ls
  W0: 1.0
  Gamma0: 10.0
  eta_c: 10.0
  beta: 0.1
  extrapolation: {points: 30, sampler: box, box: 1.0, eta_c2: 50.0}
actor: {law: modified, W0: 1.0, eta_a1: 5.0}
probing: {kind: none}
solver: {method: rk4, dt: 0.01}
logging: {every: 0.1}
checkpoint: {every: 1.0}
