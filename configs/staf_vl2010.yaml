# The StaF two-state example of Kamalapurkar, Rosenfeld & Dixon (2016), as the authors' code
# has it (scc-lab/publications-code, 2016-Automatica-MBRL-StaF/Two-State-System,
# ADPSEStaF1LEMK_PreSim.m): the VL2010 nonlinear plant, Q = I, R = 1, three StaF kernels,
# one extrapolation point drawn around the current state, their laws (critic/actor law
# `staf`). Deviations, all forced by an adaptive solver needing a right-hand side that is a
# function of the state: their point is redrawn at every right-hand-side call, ours at every
# logging time (0.01 s); see docs/BASES.md for the run and the report.
name: staf_vl2010
duration: 10.0
plant: {kind: vl2010, x0: [-1.0, 1.0]}
task: {kind: regulation}
cost: {Q: 1.0, R: 1.0, discount: 0.0, lambda_m: {kind: none}}
# dᵢ = s·{(0, 1), (0.866, −0.5), (−0.866, −0.5)}, s = 0.7
basis: {kind: staf, offsets: [[0.0, 0.7], [0.6062, -0.35], [-0.6062, -0.35]], dbar: 1.0e-5, v2: 1.0}
critic:
  law: staf
  normalizer: plain     # ρ = 1 + νωᵀω
  W0: 0.4
  Gamma0: 250.0
  eta_c: 0.001                    # ηc1
  beta: 0.003
  nu: 0.05
  gamma_bar: 1.0e5
  # x + unifrnd(−3sν(x), 3sν(x)): b = 3s = 2.1, ν with the basis' d̄ and v₂
  extrapolation: {points: 1, sampler: state, box: 2.1, spread: {dbar: 1.0e-5, v2: 1.0}, eta_c2: 0.25,
                  resample: true}
actor: {law: staf, W0: 0.28, eta_a1: 1.2, eta_a2: 0.01, eta_a: 0.001}   # Ŵa(0) = 0.7·Ŵc(0); eta_a = ηc1
probing: {kind: none}
solver: {method: dopri5, rtol: 1.0e-8, atol: 1.0e-10}
logging: {every: 0.01}
