# Slip × critic-gain grid on the paper's ρ = +0.1 settings with ν = 1 (repro_rho_pos), 32 members
# that differ only in per-member keys: they run as ONE batched simulation.
name: slip_gain
base: ../repro_rho_pos.yaml
set: {duration: 30.0, solver.blowup: 1000.0}   # a member whose state passes 1000 (m, rad) is frozen as diverged
grid:
  plant.slip: [-0.2, -0.1, -0.05, 0.0, 0.05, 0.1, 0.15, 0.2]
  critic.eta_c: [2.0, 4.0, 6.37, 8.0]
plot: {x: plant.slip, metric: error_band_abs_max}
