# The paper's robot on the bench (mwmr-torch bench configs/bench/robot.yaml): optimal_q1's problem
# (ρ = +0.1, the paper's reference and x0, 150 s, Q = I6, R = I3, no discount) and its learning laws
# (extrapolation alone, 30 redrawn orbit points), every basis from optimal_q1's PD start but the
# paper's (which has no e_v² terms to hold it: from the LQR's, {fit: lqr}). It has no
# known V*: every cell is scored against the computed optimum J*150(x0) (mwmr-torch optimum; 13 min
# once, then cached), and its evaluation.json keeps the LQR beside it (lqr_ratio). docs/BASES.md.
name: robot
problems:
  robot: ../optimal_q1.yaml
bases:
  # the paper's own 51 terms
  paper51: {basis: {kind: paper51}, critic: {W0: {fit: lqr}}, actor: {W0: {fit: lqr}}}
  # every e_i e_j (21 terms), then the same times (1, q_r, v_r): optimal_q1's own (147)
  product21: {basis: {kind: polynomial, degrees: [2], coords: [0, 1, 2, 3, 4, 5]}}
  product147:
    basis: {kind: polynomial, degrees: [2], coords: [0, 1, 2, 3, 4, 5],
            times: {degrees: [0, 1], coords: [6, 7, 8, 9, 10, 11]}}
  # e_i e_j × (1, Gaussian RBFs of x_r at 6 random centres): a plugin beside this file (147)
  qrbf147: {basis: {kind: 'quadratic_rbf:QuadraticRBF', size: 6, width: 1.0, box: 1.0}}
  # e_i e_j × (1, x_r, h(x_r)), h a random tanh net: optimal_q1_deep's (273)
  deep273: {basis: {kind: quadratic_mlp, size: 6, widths: [16], activation: tanh, linear: true}}
