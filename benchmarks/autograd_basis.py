"""Benchmark: a forward-only basis (∇φ by autograd) against the built-in basis it equals.

    python benchmarks/autograd_basis.py                       # degrees 2-4 on configs/vrabie2009.yaml
    python benchmarks/autograd_basis.py --degrees 2 --pairs 9 --seconds 10

The forward-only basis holds the very monomials of the built-in polynomial basis, written as a
user would (products of columns, ``forward`` only); autograd's ∇φ·V reaches the compiled loop
through its aten trace (mwmr_torch/bases/traced.py). Both loops are compiled first (or loaded
from the cache) with the same body; then the two are stepped alternately in this process
(``--pairs`` times after one untimed warm-up each) from the config's start over ``--seconds``,
eagerly too (one pair: eager stepping is slow). Prints the time per evaluation of each, the
median of the paired ratios (forward-only / built-in) and the largest relative difference of
the learned critic weights.
"""
from __future__ import annotations

import argparse
import itertools
import statistics
import time
from pathlib import Path

import torch
from torch import nn

ROOT = Path(__file__).resolve().parent.parent


class ForwardOnlyMonomials(nn.Module):
    """All monomials of the given degrees over z, in ``monomials``' order, as products of columns."""

    def __init__(self, dim: int, degrees):
        super().__init__()
        self.terms = [c for d in degrees for c in itertools.combinations_with_replacement(range(dim), d)]
        self.size = len(self.terms)

    def forward(self, z):
        cols = []
        for term in self.terms:  # structure, traced once: not a loop over batch rows
            v = z[:, term[0]]
            for j in term[1:]:
                v = v * z[:, j]
            cols.append(v)
        return torch.stack(cols, -1)


def problem(config: Path, degrees, seconds: float, compiled: bool, forward_only: bool, body: str):
    from mwmr_torch.core.config import load
    from mwmr_torch.engine.problem import build

    sets = [f"basis.degrees={list(degrees)}", f"duration={seconds}", f"solver.loop={body}",
            f"solver.compile={'true' if compiled else 'false'}"]
    cfg = load(config, sets)
    basis = ForwardOnlyMonomials(2, degrees) if forward_only else None
    return build(cfg, basis=basis)


def step(p, seconds: float):
    from mwmr_torch.engine.simulation import log_times, simulate

    with torch.no_grad():
        state = p.solver.init(p.learner, 0.0, p.y0)
        t0 = time.perf_counter()
        out = simulate(p.learner, p.solver, state, log_times(seconds, 0.1, []), lambda *a: False,
                       lead=p.learner.slices["xr"].stop, blowup=1e6)
        return time.perf_counter() - t0, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "vrabie2009.yaml"))
    ap.add_argument("--degrees", default="2,3,4")
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--pairs", type=int, default=7)
    ap.add_argument("--body", default="stage", choices=["stage", "step"])
    args = ap.parse_args(argv)
    torch.set_num_threads(1)  # as a run of one member steps
    degrees = [int(d) for d in args.degrees.split(",")]
    made = {k: problem(Path(args.config), degrees, args.seconds, True, k == "forward-only", args.body)
            for k in ("built-in", "forward-only")}
    from mwmr_torch.solvers.compiled import loop_report

    per_eval, outs = {k: [] for k in made}, {}
    for k, p in made.items():  # the compile (or the cache's load) and a warm-up
        step(p, args.seconds)
        rep = loop_report(p.solver, p.learner)
        print(f"{k:>12}: {rep['loop']} ({rep['loop_body']}), {p.learner.basis.size} terms, "
              f"compile {rep.get('loop_compile_seconds', 0.0):.1f} s")
    ratios = []
    for _ in range(args.pairs):
        got = {}
        for k, p in made.items():
            dt, out = step(p, args.seconds)
            got[k] = dt / out.state.stats.nfev
            per_eval[k].append(got[k])
            outs[k] = out
        ratios.append(got["forward-only"] / got["built-in"])
    N = made["built-in"].learner.basis.size
    sl = made["built-in"].learner.slices["Wc"]
    a, b = (outs[k].state.y[0, sl] for k in ("built-in", "forward-only"))
    for k in made:
        print(f"{k:>12}: {1e6 * statistics.median(per_eval[k]):8.1f} us per evaluation compiled "
              f"(median of {args.pairs}, {outs[k].state.stats.nfev} evaluations)")
    eager = {k: step(problem(Path(args.config), degrees, args.seconds, False, k == "forward-only", args.body),
                     args.seconds) for k in made}
    for k, (dt, out) in eager.items():
        print(f"{k:>12}: {1e6 * dt / out.state.stats.nfev:8.1f} us per evaluation eager")
    print(f"forward-only / built-in, compiled: {statistics.median(ratios):.2f}x (paired median, {N} terms)")
    print(f"critic weights: largest relative difference {float((a - b).abs().max() / a.abs().max()):.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
