"""Benchmark: what share of a run its samples take (issue 23: "a sample's own work ≤ 10 % of a
research run").

    python benchmarks/sample_share.py configs/optimal_q1.yaml
    python benchmarks/sample_share.py configs/optimal_q1.yaml --set duration=30 --repeat 3

Runs ``train`` in this process (warm: run it once before, so that the compiled packages are
cached) with the engine's sample step (:func:`mwmr_torch.engine.simulation._sampled`: recording,
redrawing points, logging, checkpoints) and the compiled loop's calls timed, no profiler. Prints
per run the inside-the-run time (``wall_seconds``), the samples' step and everything outside
the loop's calls (the samples' step, the engine's own Python) as shares of it. The second is
the honest measure of what samples cost: the first moves when work moves between the sample
step and the loop's calls (where every sample redraws the points, a whole-step loop evaluates
each sample's quantities at the start of its next call: inside the loop's time, not the step's).
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time

import mwmr_torch.engine.simulation as simulation
import mwmr_torch.solvers.compiled as loop
from mwmr_torch.apps.train import train
from mwmr_torch.core.config import load


def timed(owner, name: str, spent: dict, key: str) -> None:
    """Replace ``owner.name`` with a wrapper adding its wall time to ``spent[key]``."""
    inner = getattr(owner, name)

    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            spent[key] += time.perf_counter() - t0
    setattr(owner, name, wrapper)


def main() -> None:
    """Parse the arguments, run, print one line per run."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    spent = {"sample": 0.0, "loop": 0.0}
    timed(simulation, "_sampled", spent, "sample")
    timed(loop.CompiledLoop, "advance", spent, "loop")
    with tempfile.TemporaryDirectory() as out:
        for _ in range(args.repeat):
            spent.update(sample=0.0, loop=0.0)
            run = train(load(args.config, args.set), out, progress=False)
            s = json.loads((run / "summary.json").read_text())
            wall = s["wall_seconds"]
            print(f"{args.config}: inside the run {wall:.2f} s (nfev {s['nfev']}, loop {s['loop']}/{s['loop_body']}); "
                  f"the samples' step {spent['sample']:.2f} s = {spent['sample'] / wall:.1%}; "
                  f"outside the loop's calls {wall - spent['loop']:.2f} s = {(wall - spent['loop']) / wall:.1%}")


if __name__ == "__main__":
    main()
