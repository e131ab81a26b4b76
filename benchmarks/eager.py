"""Benchmark: one eager evaluation of the learner's right-hand side against the NumPy script's.

    python benchmarks/eager.py                                   # configs/vl2010_nonlinear.yaml
    python benchmarks/eager.py configs/vl2010_linear_f16.yaml --blocks 9

The same equations, the same state (benchmarks/numpy_regulation.py's ``RegulationProblem``, whose
right-hand side equals ours to 1e-12: tests/test_benchmark.py), evaluated at the config's start
state: ours eagerly (``OnlineActorCritic.forward`` under ``torch.no_grad``, one intra-op thread,
no compiled loop), the script's as ``solve_ivp`` calls it. Alternated in ``--blocks`` blocks of
``--calls`` calls each in this process; prints the median time per evaluation of each and the
median of the blocks' ratios (ours / NumPy), against issue 34's ≤ 4× (what a run that cannot
compile its loop pays per evaluation: a first run, a bench cell, a basis that does not trace).
Also the aten operations one evaluation dispatches (``torch.profiler``), the part no faster
arithmetic would remove.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))


def per_call(f, calls: int) -> float:
    """Seconds per call of ``f()`` over ``calls`` calls."""
    t0 = time.perf_counter()
    for _ in range(calls):
        f()
    return (time.perf_counter() - t0) / calls


def aten_ops(f) -> int:
    """The aten operations one call of ``f()`` dispatches (its own, not their children)."""
    from torch.profiler import profile

    with profile() as prof:
        f()
    return sum(1 for e in prof.events() if e.name.startswith("aten::") and e.cpu_parent is None)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default=str(ROOT / "configs" / "vl2010_nonlinear.yaml"))
    ap.add_argument("--blocks", type=int, default=7, help="alternated blocks (default 7)")
    ap.add_argument("--calls", type=int, default=400, help="calls per block (default 400)")
    args = ap.parse_args(argv)

    from numpy_regulation import RegulationProblem

    from mwmr_torch.core.config import load
    from mwmr_torch.engine.problem import build

    torch.set_default_dtype(torch.float64)
    torch.set_num_threads(1)
    cfg = load(args.config)
    problem = build(cfg)
    learner, y = problem.learner, problem.y0.clone()
    script = RegulationProblem(cfg)
    y_np = y[0].numpy().copy()
    with torch.no_grad():
        ours_dy = learner(0.3, y)[0].numpy()
    theirs_dy = script(0.3, y_np)
    gap = float(np.abs(ours_dy - theirs_dy).max() / max(1.0, np.abs(theirs_dy).max()))

    def ours():
        with torch.no_grad():
            learner(0.3, y)

    def theirs():
        script(0.3, y_np)

    for f in (ours, theirs):  # warm
        per_call(f, 50)
    a, b = [], []
    for _ in range(args.blocks):
        a.append(per_call(ours, args.calls))
        b.append(per_call(theirs, args.calls))
    ratios = [x / y_ for x, y_ in zip(a, b)]
    ops = aten_ops(ours)
    print(f"{Path(args.config).name}: D = {y.shape[1]}, right-hand sides equal to {gap:.1e}")
    print(f"ours (eager)   {statistics.median(a) * 1e6:9.1f} µs per evaluation ({ops} aten operations)")
    print(f"NumPy script   {statistics.median(b) * 1e6:9.1f} µs per evaluation")
    print(f"ratio          {statistics.median(ratios):9.2f}× (median of {args.blocks} blocks; issue 34: ≤ 4×)")


if __name__ == "__main__":
    main()
