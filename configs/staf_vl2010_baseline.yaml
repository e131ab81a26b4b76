# The baseline beside configs/staf_vl2010.yaml: the authors' model without StaF
# (2016-Automatica-MBRL-StaF/Two-State-System/MBRL-Without-StaF, ADPSE1LEMK_PreSim.m): the
# polynomial basis [x1², x1x2, x2²], 25 fixed concurrent-learning points on the 5×5 grid of
# [−2, 2]², ρ = 1 + νωᵀΓω, no points' term in Γ̇, and their actor's minus sign on the
# trajectory's stabilizing term (trajectory_sign: -1; their StaF model has +).
name: staf_vl2010_baseline
duration: 10.0
plant: {kind: vl2010, x0: [-1.0, 1.0]}
task: {kind: regulation}
cost: {Q: 1.0, R: 1.0, discount: 0.0, lambda_m: {kind: none}}
basis: {kind: polynomial, degrees: [2]}
critic:
  law: staf
  normalizer: gamma
  gamma_points: false
  W0: 0.2
  Gamma0: 100.0
  eta_c: 1.0
  beta: 3.0
  nu: 0.005
  gamma_bar: 1.0e5
  extrapolation: {points: 25, sampler: grid, box: 2.0, eta_c2: 2.0}
actor: {law: staf, trajectory_sign: -1, W0: 0.2, eta_a1: 10.0, eta_a2: 0.1, eta_a: 1.0}
probing: {kind: none}
solver: {method: dopri5, rtol: 1.0e-8, atol: 1.0e-10}
logging: {every: 0.01}
