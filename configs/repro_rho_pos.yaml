# Working configuration for ρ = +0.1 (docs/REPRODUCTION.md): the paper's algorithm and settings
# (laws (29) and (34), the 51-term basis, Q = I, R = I, 150 s, probing off at 50 s) with ONE
# named deviation:
#   - critic.nu: 1.0 instead of the printed 0.002 (the normalization m_σ² = 1 + νσᵀΓσ of (29)).
#     With ν = 0.002 the printed ρ = +0.1 gains run away for every slip tried (ρ = 0.1, 0, −0.1).
# Best band reached: |e| ≤ 0.0073 over 100–150 s (the paper's 0.006 was not reached; the LQR
# optimum of this cost gives 0.044 — see the report for why the band is not an optimality property).
# Inherited unstated choices: lambda_m none, probing channels same, dopri5 rtol 1e-6 / atol 1e-8.
name: repro_rho_pos
duration: 150.0
plant:
  kind: mecanum3
  slip: 0.1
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
  eta_c: 6.37
  beta: 0.001
  nu: 1.0          # DEVIATION (paper: 0.002)
actor:
  law: modified        # (34)
  W0: 6.0
  eta_a1: 7.8
  eta_a2: 0.001
  eta_a: 0.001
probing: {kind: paper, scale: 1.0, until: 50.0, channels: same}
solver: {method: dopri5, rtol: 1.0e-6, atol: 1.0e-8}
logging: {every: 0.05}
