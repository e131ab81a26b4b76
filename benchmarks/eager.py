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

``--interpreters`` also times the same right-hand side traced once into aten operations
(``make_fx``) and run by the interpreters torch has below our Python: the traced
``torch.fx.GraphModule`` (Python calling each operator) and TorchScript (``torch.jit.trace`` of
that graph, deprecated in torch 2.x), each checked equal to ours first: what an eager path
that skips our Python would gain.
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
    ap.add_argument("--interpreters", action="store_true",
                    help="also the traced graph through torch.fx and TorchScript (see above)")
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

    others = interpreters(learner, y) if args.interpreters else {}
    for f in (ours, theirs, *others.values()):  # warm
        per_call(f, 50)
    a, b, c = [], [], {k: [] for k in others}
    for _ in range(args.blocks):
        a.append(per_call(ours, args.calls))
        b.append(per_call(theirs, args.calls))
        for k, f in others.items():
            c[k].append(per_call(f, args.calls))
    ratios = [x / y_ for x, y_ in zip(a, b)]
    ops = aten_ops(ours)
    print(f"{Path(args.config).name}: D = {y.shape[1]}, right-hand sides equal to {gap:.1e}")
    print(f"ours (eager)   {statistics.median(a) * 1e6:9.1f} µs per evaluation ({ops} aten operations)")
    print(f"NumPy script   {statistics.median(b) * 1e6:9.1f} µs per evaluation")
    print(f"ratio          {statistics.median(ratios):9.2f}× (median of {args.blocks} blocks; issue 34: ≤ 4×)")
    for k, v in c.items():
        print(f"{k:<14} {statistics.median(v) * 1e6:9.1f} µs per evaluation: "
              f"{statistics.median([x / y_ for x, y_ in zip(v, b)]):.2f}× the script, "
              f"{statistics.median([x / y_ for x, y_ in zip(v, a)]):.2f}× ours")


def interpreters(learner, y) -> dict:
    """``{name: call}``: the right-hand side traced into aten operations (``make_fx``, real
    tensors: the start state's graph), run as a ``torch.fx.GraphModule`` and through
    TorchScript; each equal to ours at another time and state (else the run stops)."""
    import warnings

    from torch.fx.experimental.proxy_tensor import make_fx

    t = torch.tensor(0.3, dtype=y.dtype)
    with torch.no_grad():
        graph = make_fx(lambda t, y: learner(t, y))(t, y)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch.jit.trace's DeprecationWarning
            script = torch.jit.trace(graph, (t, y), check_trace=False)
        t2, y2 = torch.tensor(1.7, dtype=y.dtype), y * 1.1
        want = learner(t2, y2)
        for name, g in (("torch.fx", graph), ("TorchScript", script)):
            gap = float((g(t2, y2) - want).abs().max())
            if gap > 1e-12 * max(1.0, float(want.abs().max())):
                raise SystemExit(f"the {name} graph differs from the right-hand side by {gap:.1e}")

    def run(g):
        def call():
            with torch.no_grad():
                g(t, y)
        return call
    return {"torch.fx": run(graph), "TorchScript": run(script)}


if __name__ == "__main__":
    main()
