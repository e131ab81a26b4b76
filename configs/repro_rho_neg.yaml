# Working configuration for ρ = −0.1 (docs/REPRODUCTION.md): the paper's exact settings — no
# deviation was needed: over 100–150 s the error stays within (−0.0045, 0.0036) (paper:
# (−0.004, 0.006)), ‖Ŵc − Ŵa‖/‖Ŵc‖ = 8.3e-4 and the weights change by 1e-4 of their norm.
# Inherited unstated choices: lambda_m none, probing channels same, dopri5 rtol 1e-6 / atol 1e-8.
name: repro_rho_neg
duration: 150.0
plant:
  kind: mecanum3
  slip: -0.1
  x0: [1.8, 1.6, 1.4, 0.0, 0.0, 0.0]
task:
  kind: tracking
  reference: {kind: harmonic, amplitude: [0.5, 1.0, 1.0], omega: [2.0, 1.0, 0.5], phase: [0.0, 0.0, 0.0]}
cost:
  Q: 1.0            # Q = I6
  R: 1.0            # R = I3
  discount: 0.0001  # γ
  lambda_m: {kind: none}
basis: {kind: paper51}
critic:
  law: normalized_ls   # (29)
  W0: 200.0
  Gamma0: 10.0
  eta_c: 2.0
  beta: 0.001
  nu: 0.002
actor:
  law: modified        # (34)
  W0: 6.0
  eta_a1: 1.2
  eta_a2: 0.001
  eta_a: 0.001
probing: {kind: paper, scale: 1.0, until: 50.0, channels: same}
solver: {method: dopri5, rtol: 1.0e-6, atol: 1.0e-8}
logging: {every: 0.05}
