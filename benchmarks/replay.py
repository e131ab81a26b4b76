"""Replay one run's compiled-loop calls through several packages of the same loop, alternated in
one process: what a change to the loop's program (or to the compiler's options) does to the
package's own time, without the run's samples, logging or start-up around it.

    python benchmarks/replay.py configs/repro_rho_pos.yaml OLD.pt2 NEW.pt2 [--rounds 6] [--set k=v ...]

The run is made once with ``solver.compile=cached`` (its loop must be cached: run the config
once first), its package's inputs at every call are kept, and each round replays all of them
through each package in turn. Prints each round's seconds and every package's ratio to the
first, then the median ratios; the last call's state of every package must equal the first's
(rtol 1e-9), else the packages are not the same loop. Packages are the ``.pt2`` files of
``$MWMR_TORCH_CACHE/loops`` (a copy of one, compiled from other sources or options, can sit
anywhere).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch


def capture(config: str, sets: list[str]) -> list[tuple[list, list]]:
    """The inputs of every package call of one run of ``config`` (its loop cached)."""
    from mwmr_torch.apps.train import train
    from mwmr_torch.core.config import load
    from mwmr_torch.solvers.compiled import runtime

    calls, orig = [], runtime.Package.__call__

    def kept(self, tensors, *args):
        calls.append(([t.clone() for t in tensors], [a.clone() for a in args]))
        return orig(self, tensors, *args)

    runtime.Package.__call__ = kept
    try:
        with tempfile.TemporaryDirectory() as out:
            train(load(config, ["solver.compile=cached", *sets]), out, progress=False)
    finally:
        runtime.Package.__call__ = orig
    return calls


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("packages", nargs="+", type=Path)
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    a = ap.parse_args(argv)
    from mwmr_torch.solvers.compiled import runtime

    calls = capture(a.config, a.sets)
    if not calls:
        print("the run made no compiled call: run the config once (its loop compiled), then again", file=sys.stderr)
        return 2
    packages = [runtime.Package(p) for p in a.packages]
    print(f"{len(calls)} calls; packages: " + ", ".join(p.name for p in a.packages))
    rounds, first = [], None
    for _ in range(a.rounds):
        line = []
        for i, pkg in enumerate(packages):
            t0 = time.perf_counter()
            for tensors, args in calls:
                out = pkg(tensors, *[x.clone() for x in args])
            line.append(time.perf_counter() - t0)
            if first is None:
                first = out[2]
            elif not torch.allclose(out[2], first, rtol=1e-9, atol=1e-12):
                print(f"{a.packages[i].name}: its last state differs from the first package's by "
                      f"{(out[2] - first).abs().max().item():.3g}: not the same loop", file=sys.stderr)
                return 1
        rounds.append(line)
        print(" ".join(f"{v:.3f} s" for v in line) + "   ratios " + " ".join(f"{v / line[0]:.3f}" for v in line[1:]))
    for i, p in enumerate(a.packages[1:], 1):
        print(f"{p.name}: median ratio {statistics.median(r[i] / r[0] for r in rounds):.3f} "
              f"(shortest {min(r[i] for r in rounds):.3f} s against {min(r[0] for r in rounds):.3f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
