# Fig. 7 conditions (ρ = +0.1): the same robot, slip, reference, initial state and 150 s as
# Figs. 3–4. The learned controller uses the working configuration repro_rho_pos.yaml (the
# paper's exact ρ = +0.1 settings run away, docs/REPRODUCTION.md); one deviation: critic.nu = 1.
name: compare_rho_pos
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
