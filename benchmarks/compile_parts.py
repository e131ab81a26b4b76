"""Benchmark: where one compile of the stepping loop spends its time, beside AOTInductor's floor.

    python benchmarks/compile_parts.py                                  # configs/vl2010_nonlinear.yaml
    python benchmarks/compile_parts.py configs/repro_rho_pos.yaml --body step

Compiles the config's loop (``SteppingLoop``, the stage body unless ``--body step``) in this
process, as a compile's child process does (one thread, ``compile_threads = 1``), into a package
in a temporary folder, with torch's compiler caches where they are (the machine's own: what a
user's next structure meets); then a two-operation program the same way: the part of every
compile that no smaller loop removes. Prints each part's seconds: the export, AOTInductor's own
Python (lowering, code generation), each C++ compiler call by what it builds (the wrapper, the
kernels, precompiled headers, the link, torch's one-off probes) and their ratio to the floor.
Measured against issue 34's ≤ 10 s (a 2-D problem) and ≤ 15 s (the flagship).
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent


def part_of(cmd) -> str:
    """What a C++ compiler call builds, from its command line: ``wrapper``, ``kernels``,
    ``headers`` (precompiling or hashing the common include files), ``link`` or ``probe``
    (torch's checks of the compiler and the vector instructions)."""
    words = [str(w) for w in cmd] if isinstance(cmd, (list, tuple)) else str(cmd).split()
    text = " ".join(words)
    if ".wrapper.cpp" in text:
        return "wrapper"
    if ".kernel.cpp" in text:
        return "kernels"
    if "header.hpp" in text or "c++-header" in text or "openssl" in text:
        return "headers"
    if any(w.endswith(".o") for w in words) and not any(w.endswith(".cpp") for w in words):
        return "link"
    return "probe"


class Calls:
    """Times every ``subprocess.run`` (the C++ compiler's calls) while it is entered."""

    def __init__(self):
        self.parts: dict[str, float] = {}

    def __enter__(self):
        self._run = subprocess.run

        def timed(cmd, *a, **k):
            t0 = time.perf_counter()
            try:
                return self._run(cmd, *a, **k)
            finally:
                part = part_of(cmd)
                self.parts[part] = self.parts.get(part, 0.0) + time.perf_counter() - t0
        subprocess.run = timed
        return self

    def __exit__(self, *exc):
        subprocess.run = self._run


def compile_parts(program: torch.nn.Module, args: tuple, options: dict, dynamic_shapes=None) -> dict:
    """Export ``program`` on ``args`` and AOT-compile it into a temporary package: seconds of
    ``export``, ``inductor`` (AOTInductor less its compiler calls), each compiler part and
    ``total``."""
    t0 = time.perf_counter()
    with torch.no_grad():
        exported = torch.export.export(program, args, strict=True, dynamic_shapes=dynamic_shapes)
    t1 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d, Calls() as calls:
        torch._inductor.aoti_compile_and_package(exported, package_path=str(Path(d) / "p.pt2"), inductor_configs=options)
    t2 = time.perf_counter()
    out = {"export": t1 - t0, "inductor": (t2 - t1) - sum(calls.parts.values()), **calls.parts}
    out["total"] = t2 - t0
    return out


class _Floor(torch.nn.Module):
    def forward(self, x):
        return (2.0 * x).sin() @ x.T


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default=str(ROOT / "configs" / "vl2010_nonlinear.yaml"))
    ap.add_argument("--body", choices=("stage", "step"), default="stage", help="the loop's body (default stage)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config overrides")
    ap.add_argument("--no-floor", action="store_true", help="skip the two-operation program")
    args = ap.parse_args(argv)

    import warnings

    from mwmr_torch.bases import traced
    from mwmr_torch.core.config import load
    from mwmr_torch.engine.problem import build
    from mwmr_torch.solvers.compiled import SteppingLoop, rhs_tensors
    from mwmr_torch.solvers.compiled.build import _inductor_options
    from mwmr_torch.solvers.compiled.program import example_args, rows_dynamic

    torch.set_default_dtype(torch.float64)
    torch.set_num_threads(1)
    torch._inductor.config.compile_threads = 1  # as the compile's child process
    warnings.simplefilter("ignore")
    p = build(load(args.config, args.set))
    s, f = p.solver, p.learner
    if s.tableau is None:
        sys.exit(f"compile_parts: {args.config} has no compiled loop (solver.method without a tableau)")
    lead = f.slices["xr"].stop
    loop = SteppingLoop(f, s.tableau, rhs_tensors(f)[0], lead, s.controller if s.tableau.e is not None else None,
                        1_000_000, args.body == "step")
    with traced.prepared(f, p.y0.dtype, p.y0.device):
        ours = compile_parts(loop, example_args(f, loop, p.y0), _inductor_options(p.y0),
                             rows_dynamic(f, None, loop.dense, loop.unroll))
    names = ["export", "inductor", "wrapper", "kernels", "headers", "link", "probe", "total"]
    print(f"# {Path(args.config).name}, {args.body} body, state {tuple(p.y0.shape)}; torch {torch.__version__}")
    floor = None
    if not args.no_floor:
        floor = compile_parts(_Floor(), (torch.randn(3, 3),), {"cpp.threads": 1})
    print(f"{'part':10s} {'ours s':>8s}" + ("" if floor is None else f" {'floor s':>8s}"))
    for n in names:
        line = f"{n:10s} {ours.get(n, 0.0):8.2f}"
        if floor is not None:
            line += f" {floor.get(n, 0.0):8.2f}"
        print(line)
    if floor is not None:
        print(f"ratio: ours / the two-operation floor = {ours['total'] / floor['total']:.2f}; "
              f"ours less the floor {ours['total'] - floor['total']:.2f} s")


if __name__ == "__main__":
    main()
