# The basis bench: every basis on every problem with a known optimum (mwmr-torch bench).
# Every cell also scores its start (start_cost_ratio); bench_summary.csv has the seeds' spread.
# Each problem's config is run with the basis entry's overrides; the problem's gains are kept,
# and its start is a quadratic V₀ ({P: …}: exact on polynomial bases, a least-squares fit on
# the others). Results and timings: docs/BASES.md.
name: bases
problems:
  # the same start V₀ = xᵀx on every basis (on a polynomial basis its exact weights, else a
  # least-squares fit): the configs' own W0 = 1 means a different V₀ on every basis
  vl2010: {config: ../vl2010_nonlinear_extrapolation.yaml, set: {critic.W0: {P: 1.0}, actor.W0: {P: 1.0}}}
  vrabie2009: {config: ../vrabie2009.yaml, set: {critic.W0: {P: 1.0}, actor.W0: {P: 1.0}}}
  # the LQR's start on every basis ({fit: lqr}: exact where the basis holds the quadratics, else
  # fitted): the config's own V₀ = x1² + 0.5x2² stabilizes as a quadratic, but its least-squares
  # fit on the RBF and MLP bases gives a start that diverges (docs/BASES.md)
  oscillator: {config: ../oscillator.yaml, set: {critic.W0: {fit: lqr}, actor.W0: {fit: lqr}}}
  f16: {config: ../vl2010_linear_f16_extrapolation.yaml, set: {critic.W0: {P: 1.0}, actor.W0: {P: 1.0}}}
bases:
  poly2: {basis: {kind: polynomial, degrees: [2]}}
  # deliberately short: x1², x1x2 and no x2² (so no quadratic start either: every weight 1)
  poly2_short: {basis: {kind: polynomial, exponents: [[2, 0], [1, 1]]}, critic: {W0: 1.0}, actor: {W0: 1.0}}
  poly24: {basis: {kind: polynomial, degrees: [2, 4]}}
  poly246: {basis: {kind: polynomial, degrees: [2, 4, 6]}}
  # complete families: every monomial of the degrees (the symmetric ones above skip odd degrees,
  # and the oscillator's V* is not even in x1)
  poly23: {basis: {kind: polynomial, degrees: [2, 3]}}
  poly234: {basis: {kind: polynomial, degrees: [2, 3, 4]}}
  rbf9: {basis: {kind: rbf, centres: {grid: 3, box: 1.0}, width: 0.75}}
  rbf25: {basis: {kind: rbf, centres: {grid: 5, box: 1.0}, width: 0.5}}
  mlp8: {basis: {kind: mlp, size: 8, widths: [16]}, seeds: [0, 1, 2, 3, 4]}   # random features: 5 draws
  staf3:
    basis: {kind: staf, offsets: [[0.0, 0.7], [0.6062, -0.35], [-0.6062, -0.35]], dbar: 1.0e-5, v2: 1.0}
    critic: {extrapolation: {sampler: state, box: 2.1, spread: {dbar: 1.0e-5, v2: 1.0}, resample: true}}
seeds: [0]
set:
  # a regulation run from |x0| ≤ 1 whose state leaves |x| ≤ 100 has diverged: stop it there (with the 1e6
  # default, and 1000, a short basis run crawled on for many minutes with ever smaller steps)
  solver.blowup: 100.0
  # every cell is a structure of its own: compiling each first (~20–40 s cold here) costs more
  # than stepping it eagerly (~3–25 s a cell), so with auto (the default) the cells step through
  # the loops cached already, else eagerly, while one process beside compiles the structures for
  # the benches after this one (docs/BASES.md); false: every cell eager, nothing compiled
  solver.compile: auto
# a batch still running after this many wall seconds is stopped: its cells are `timeout` rows
budget: 240
