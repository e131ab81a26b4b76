"""Benchmark: a research config's stepping against NumPy floors, alternated in one process.

    python benchmarks/floor.py configs/optimal_q1.yaml
    python benchmarks/floor.py configs/optimal_q1_deep.yaml --blocks 10 --threads 2
    python benchmarks/floor.py configs/optimal_q1.yaml --all-in --blocks 4   # whole runs: issue 37, item 1

Per evaluation, at the config's sizes (N terms, P = 1 + K points), on one thread:

- ``gemm``: the GEMM floor of issue 23 (item 2; benchmarks/run.py times these same callables
  in fresh processes for its research rows): ΓS, (ΓS)ᵀ(ΓS), SᵀŴ;
- ``torch_gemm``: the same three products in torch (MKL, as our loop calls them; one thread);
- ``method``: a Dopri5 step of the whole state [x | x_r | Ŵc | Ŵa | Γ | J] whose right-hand side
  is that floor's arithmetic alone (written into the Γ̇ and Ŵ̇c blocks), with what the step
  itself must do: each stage's y + hΣ a_ij k_j (one GEMV over the stacked stages, one pass),
  the error estimate and its norm — a step's time over its six new evaluations;
- ``numpy_eval``: one call of benchmarks/numpy_research.py's right-hand side (the researcher's
  NumPy: the model at the points, ∇φ by hand, the laws), where the config is one it implements.

Ours: the config's problem stepped from its start for ``--seconds`` through
``engine.simulation.simulate`` with ``--threads`` intra-op threads (1, as a run of one member
steps), as benchmarks/ab.py steps it: the compiled loop where the config's whole run would
take one (cached, else compiled now), no samples. One block times each side once, in turn;
prints each side's median and shortest per evaluation and the median of the paired ratios
ours / side, the figures to quote (the machines here are shared: absolute times move ±30 %).

``--all-in``: ours is instead a whole warm ``mwmr-torch train CONFIG`` (a fresh process, the
config's defaults, its logging and checkpoints included) per block, judged by its own
``wall_seconds / nfev`` (the all-in cost of issue 37's item 1); two untimed runs first (the
first compiles where the cache lacks the loop), and every compile a run leaves beside it
ended before the first timed one (``--seconds`` and ``--threads`` do not apply: a run takes
its config's duration and one thread, as any run of one member). The floors are timed in this
process between the runs.
The script runs itself again first with the command line's launch settings (mwmr_torch/_launch.py:
``MWMR_TORCH_TCACHE=0`` measures glibc's default allocator, ``MWMR_TORCH_MKL_SHIM=0`` MKL's own
kernels on an AMD processor).
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # NumPy's BLAS on one thread, before NumPy loads


def _as_the_command_line() -> None:
    """Run again with the command line's launch settings (mwmr_torch/_launch.py, read as a file:
    importing the package would load torch first)."""
    import importlib.util

    here = os.path.dirname(os.path.abspath(__file__))
    spec = importlib.util.spec_from_file_location("_launch", os.path.join(here, "..", "mwmr_torch", "_launch.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.run_again_tuned()


_as_the_command_line()

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

#: Dormand–Prince 5(4): the stage coefficients a_ij (rows 2–7) and b − b̂ (the error weights)
A = [[1 / 5], [3 / 40, 9 / 40], [44 / 45, -56 / 15, 32 / 9],
     [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
     [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
     [35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84]]
E = [71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40]


def per_call(f, n: int) -> float:
    """Seconds per call of ``f`` over ``n`` calls after one untimed call.

    Args:
        f: the callable.
        n: calls timed.
    """
    f()
    t0 = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t0) / n


def gemm_floor(N: int, P: int):
    """The GEMM floor's arithmetic for ``N`` terms and ``P`` points, as a callable.

    Args:
        N: terms.
        P: points (the trajectory's and the extrapolation points).
    """
    rng = np.random.default_rng(0)
    G = rng.standard_normal((N, N))
    G = G @ G.T
    S, W = rng.standard_normal((P, N)), rng.standard_normal(N)

    def f():
        GS = S @ G
        return GS.T @ GS, S @ W
    return f


def torch_gemm_floor(N: int, P: int):
    """The GEMM floor's arithmetic in torch (float64, into preallocated outputs: the MKL calls
    our compiled loop makes), as a callable.

    Args:
        N: terms.
        P: points.
    """
    import torch

    g = torch.Generator().manual_seed(0)
    G = torch.randn(N, N, dtype=torch.float64, generator=g)
    G = G @ G.T
    S, W = torch.randn(P, N, dtype=torch.float64, generator=g), torch.randn(N, dtype=torch.float64, generator=g)
    f64 = torch.float64
    GS, out, sw = torch.empty(P, N, dtype=f64), torch.empty(N, N, dtype=f64), torch.empty(P, dtype=f64)

    def f():
        torch.mm(S, G, out=GS)
        torch.mm(GS.T, GS, out=out)
        torch.mv(S, W, out=sw)
    return f


def method_floor(N: int, P: int, h: float = 1e-3):
    """One Dopri5 step of the learner's state whose right-hand side is the GEMM floor's
    arithmetic alone, as a callable (its time / 6 is the method floor per evaluation).

    Args:
        N: terms.
        P: points.
        h: the step (its value does not change the arithmetic).
    """
    rng = np.random.default_rng(1)
    D = 12 + 2 * N + N * N + 1
    g0 = 12 + 2 * N
    S, W = rng.standard_normal((P, N)), rng.standard_normal(N)
    y = rng.standard_normal(D)
    G = rng.standard_normal((N, N))
    y[g0:g0 + N * N] = (G @ G.T).ravel()
    ks, ys, comb = np.zeros((7, D)), np.empty(D), np.empty(D)
    a_rows = [h * np.asarray(a) for a in A]
    e_row = h * np.asarray(E)

    def rhs(yv, out):
        GS = S @ yv[g0:g0 + N * N].reshape(N, N)
        np.dot(GS.T, GS, out=out[g0:g0 + N * N].reshape(N, N))
        np.dot(S.T, S @ W, out=out[12:12 + N])

    rhs(y, ks[0])  # first-same-as-last: a step's first stage is the last step's seventh

    def step():
        for i, a in enumerate(a_rows, start=1):
            np.dot(a, ks[:i], out=comb)
            np.add(y, comb, out=ys)
            rhs(ys, ks[i])
        err = e_row @ ks
        scale = 1e-8 + 1e-6 * np.maximum(np.abs(y), np.abs(ys))
        return np.sqrt(np.mean((err / scale) ** 2))
    return step


def whole_runs(config: str, sets: list[str]):
    """``(per_eval, how)``: a function that runs ``mwmr-torch train CONFIG`` once in a fresh
    process and returns its ``wall_seconds / nfev``, after two untimed runs and every compile
    they left beside them; and how the runs step.

    Args:
        config: the config's path.
        sets: ``--set`` overrides.
    """
    import atexit
    import json
    import shutil

    from run import compiles_ended, ours

    from mwmr_torch.solvers.compiled import cache_root

    env = dict(os.environ, MWMR_TORCH_CACHE=str(cache_root()))
    out = Path(tempfile.mkdtemp(prefix="floor-all-in-"))
    atexit.register(shutil.rmtree, out, True)
    args = ["train", config, *[a for o in sets for a in ("--set", o)]]

    def summary() -> dict:
        _, run = ours(args, env, out)
        got = json.loads((run / "summary.json").read_text())
        if got["status"] != "completed":
            raise SystemExit(f"floor.py: the run did not complete ({got['status']}: {got.get('reason')})")
        return got

    for _ in range(2):
        first = summary()
        compiles_ended(env)

    def per_eval() -> float:
        got = summary()
        return got["wall_seconds"] / got["nfev"]
    return per_eval, (f"whole warm runs ({first['loop']} loop, {first.get('loop_body') or first.get('loop_reason')}; "
                      f"{first['nfev']} evaluations a run), wall_seconds / nfev")


def numpy_eval(cfg: dict, tmp: Path):
    """One call of numpy_research.py's right-hand side at the config's start, as a callable;
    None where that script does not implement the config."""
    try:
        from numpy_research import ResearchProblem
        from run import research_data
    except ImportError:  # SciPy absent (the bench extra): that row is left out
        return None
    data = tmp / "research.npz"
    try:
        research_data(cfg, data)
        prob = ResearchProblem(dict(cfg, _data=str(data)))
    except (ValueError, KeyError, AttributeError):
        return None
    y = prob.y0.copy()
    return lambda: prob(0.0, y)


def main(argv=None) -> int:
    """Parse the arguments, alternate the sides, print the medians and the paired ratios."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE")
    ap.add_argument("--blocks", type=int, default=10, help="timed blocks, each side once a block (default 10)")
    ap.add_argument("--seconds", type=float, default=2.0, help="simulated seconds of our advance (default 2)")
    ap.add_argument("--threads", type=int, default=1, help="our intra-op threads (default 1, as a run of one member)")
    ap.add_argument("--all-in", action="store_true",
                    help="ours: a whole warm `mwmr-torch train` per block, its wall_seconds / nfev")
    args = ap.parse_args(argv)
    if args.blocks < 1 or args.threads < 1 or args.seconds <= 0:
        raise SystemExit("floor.py: --blocks and --threads must be at least 1 and --seconds positive")
    import torch
    from ab import side

    from mwmr_torch.core.config import ConfigError, load

    torch.set_num_threads(args.threads)
    try:
        cfg = load(args.config, args.set)
    except (ConfigError, OSError) as exc:
        raise SystemExit(f"floor.py: {exc}") from None
    if args.all_in:
        per_eval, how = whole_runs(str(Path(args.config).resolve()), args.set)
    else:
        advance, nfev, how = side("mwmr_torch", str(Path(args.config).resolve()), args.set, args.seconds)
        how = f"{how}, {nfev} evaluations per {args.seconds:g}-s advance, {args.threads} thread(s)"

        def per_eval() -> float:
            t0 = time.perf_counter()
            advance()
            return (time.perf_counter() - t0) / nfev
    extrapolation = cfg["critic"].get("extrapolation") or {}
    with tempfile.TemporaryDirectory() as tmp:
        import mwmr_torch.engine.problem as problem

        N = problem.build(cfg).learner.basis.size
        P = 1 + int(extrapolation.get("points") or 0)
        sides = {"gemm": (gemm_floor(N, P), 1), "torch_gemm": (torch_gemm_floor(N, P), 1),
                 "method": (method_floor(N, P), 6)}
        researcher = numpy_eval(cfg, Path(tmp))
        if researcher is not None:
            sides["numpy_eval"] = (researcher, 1)
        print(f"# {Path(args.config).name}: N = {N}, P = {P}; ours: {how}; NumPy on one thread", flush=True)
        times = {"ours": [], **{k: [] for k in sides}}
        for _ in range(args.blocks):
            times["ours"].append(per_eval())
            for name, (f, evaluations) in sides.items():
                t0 = time.perf_counter()
                f()
                one = time.perf_counter() - t0  # as many calls as fill about a tenth of a second
                times[name].append(per_call(f, max(3, min(2000, int(0.1 / max(one, 1e-6))))) / evaluations)
    for name, ts in times.items():
        line = f"{name:10s} median {statistics.median(ts) * 1e6:8.1f} us, shortest {min(ts) * 1e6:8.1f} us per evaluation"
        if name != "ours":
            paired = statistics.median(a / b for a, b in zip(times["ours"], ts))
            line += f"; paired ours/{name} {paired:.2f}"
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
