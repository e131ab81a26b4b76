"""Accuracy benchmark: the project's train path against NumPy + SciPy and torchdiffeq, in one
process, each checked against a tight solution (benchmarks/run.py times whole processes).

    python benchmarks/accuracy.py                  # the paper's ρ = +0.1 config, 150 s (~20 min)
    python benchmarks/accuracy.py --duration 2 --members 2 --baseline-runs 1 --no-compile   # smoke

In one process it times, on one config:
  (a) ``mwmr_torch.apps.train.train`` (what ``mwmr-torch train`` runs: logging, TensorBoard,
      checkpoints included), dopri5 at the config's tolerances, ``solver.compile`` on;
  (b) benchmarks/numpy_baseline.py with ``scipy.integrate.solve_ivp`` (RK45, same tolerances);
  (c) torchdiffeq's dopri5 on the project's own right-hand side (eager), same tolerances;
  (d) a batch of ``--members`` configs (slips × critic gains) through ``mwmr_torch.apps.sweep``
      (per-member step sizes; member folders, tables and TensorBoard included), against (b)
      run ``--baseline-runs`` times on members spread over the batch (extrapolated to the
      whole batch unless every member is run).
Before comparing times it checks every result against a tight solution (our dopri5 at
``--reference-rtol``) at the sample times and prints how far each one follows it.
It ends with the time per right-hand-side evaluation and a lower bound from the operation
count of one evaluation. ``--json`` writes every number to a file.
"""
from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from numpy_baseline import PaperProblem  # noqa: E402
from numpy_baseline import simulate as scipy_simulate
from run import machine, op_count  # noqa: E402

from mwmr_torch.apps.sweep import sweep  # noqa: E402
from mwmr_torch.apps.train import train  # noqa: E402
from mwmr_torch.core.config import load, parameter  # noqa: E402
from mwmr_torch.engine.problem import build  # noqa: E402
from mwmr_torch.engine.simulation import (
    log_times,  # noqa: E402
    simulate,  # noqa: E402
)

ROOT = Path(__file__).resolve().parent.parent


def sample_times(cfg: dict) -> np.ndarray:
    """The train path's logging times, t = 0 included."""
    until = parameter(cfg, "probing", "until", math.inf)
    return np.array([0.0] + list(log_times(cfg["duration"], cfg["logging"]["every"], [until])))


def reference(cfg: dict, rtol: float) -> tuple[np.ndarray, dict]:
    """Plant states ``(T, 6)`` at the sample times from our dopri5 at a tight tolerance."""
    tight = copy.deepcopy(cfg)
    tight["solver"].update(rtol=rtol, atol=rtol * 1e-2)
    problem = build(tight)
    L, solver = problem.learner, problem.solver
    xs, t0 = [], time.perf_counter()

    def on_sample(i, t, y, alive):
        xs.append(y[0, :6].numpy().copy())
        return False

    with torch.no_grad():
        state = solver.init(L, 0.0, problem.y0)
        xs.append(state.y[0, :6].numpy().copy())
        out = simulate(L, solver, state, [float(t) for t in sample_times(cfg)[1:]], on_sample,
                       lead=L.slices["xr"].stop, blowup=cfg["solver"]["blowup"])
    return np.array(xs), {"wall": time.perf_counter() - t0, "nfev": out.state.stats.nfev}


def agreement(x: np.ndarray, x_ref: np.ndarray, t: np.ndarray, tol: float) -> dict:
    """How closely plant states ``(T, 6)`` follow the reference.

    Returns the largest deviation over the whole run and over the stretch where the
    reference is followed (the *horizon*: the last time before the deviation first exceeds
    ``tol``·(1 + |x_ref|)), and that horizon.
    """
    dev = np.abs(x - x_ref).max(-1)
    bound = tol * (1 + np.abs(x_ref).max(-1))
    over = np.nonzero(dev > bound)[0]
    k = int(over[0]) if len(over) else len(t)
    return {"max_dev": float(dev.max()), "horizon": float(t[k - 1]) if k else 0.0,
            "max_dev_within_horizon": float(dev[:k].max()) if k else float("nan")}


class Counted(torch.nn.Module):
    """A right-hand side that counts its calls (for torchdiffeq's nfev)."""

    def __init__(self, f):
        super().__init__()
        self.f, self.n = f, 0

    def forward(self, t, y):
        self.n += 1
        return self.f(t, y)


def run_train(cfg: dict, out: Path) -> dict:
    t0 = time.perf_counter()
    run_dir = train(cfg, out, progress=False)
    wall = time.perf_counter() - t0
    s = json.loads((run_dir / "summary.json").read_text())
    x = np.load(run_dir / "trajectory.npz")["x"][:, 0]
    return {"wall": wall, "nfev": s["nfev"], "steps": s["n_accepted"] + s["n_rejected"], "x": x, "status": s["status"]}


def run_scipy(cfg: dict) -> dict:
    t = sample_times(cfg)
    t0 = time.perf_counter()
    sol, prob = scipy_simulate(cfg, t)
    wall = time.perf_counter() - t0
    x = sol.y[:6].T
    if x.shape[0] < len(t):  # failed early: pad so the comparison shows it
        x = np.vstack((x, np.full((len(t) - x.shape[0], 6), np.nan)))
    return {"wall": wall, "nfev": int(sol.nfev), "steps": int(sol.t.size), "x": x, "status": sol.message}


def run_torchdiffeq(cfg: dict) -> dict | None:
    try:
        from torchdiffeq import odeint
    except ImportError:
        return None
    problem = build(cfg)
    f = Counted(problem.learner)
    t = torch.as_tensor(sample_times(cfg), dtype=torch.float64)
    t0 = time.perf_counter()
    with torch.no_grad():
        ys = odeint(f, problem.y0, t, method="dopri5", rtol=cfg["solver"]["rtol"], atol=cfg["solver"]["atol"])
    wall = time.perf_counter() - t0
    return {"wall": wall, "nfev": f.n, "steps": None, "x": ys[:, 0, :6].numpy(), "status": "completed"}


def batch_members(cfg: dict, n: int) -> list[tuple[float, float]]:
    """n (slip, η_c) pairs: slips over [−0.2, 0.2] × critic gains around the config's."""
    gains = [parameter(cfg, "critic", "eta_c", 1.0) * f for f in (0.5, 1.0, 1.5, 2.0)][: max(1, min(4, n))]
    n_slip = math.ceil(n / len(gains))
    slips = np.linspace(-0.2, 0.2, n_slip) if n_slip > 1 else np.array([parameter(cfg, "plant", "slip", 0.0)])
    return [(round(float(s), 6), g) for s in slips for g in gains][:n]


def run_batch(config_path: Path, overrides: list[str], pairs, out: Path) -> dict:
    spec = {"name": "bench_batch", "base": str(config_path.resolve()),
            "set": {k: yaml.safe_load(v) for k, v in (o.split("=", 1) for o in overrides)},
            "zip": {"plant.slip": [p[0] for p in pairs], "critic.eta_c": [p[1] for p in pairs]}}
    out.mkdir(parents=True, exist_ok=True)
    sweep_file = out / "bench_sweep.yaml"
    sweep_file.write_text(yaml.safe_dump(spec))
    t0 = time.perf_counter()
    sweep_dir = sweep(sweep_file, out, log=lambda *_: None)
    wall = time.perf_counter() - t0
    runs = sorted(p for p in sweep_dir.iterdir() if p.is_dir())
    summaries = [json.loads((r / "summary.json").read_text()) for r in runs]
    xs = [np.load(r / "trajectory.npz")["x"][:, 0] for r in runs]
    return {"wall": wall, "nfev": int(sum(s["nfev"] for s in summaries)), "member_nfev": [s["nfev"] for s in summaries],
            "members": len(runs), "xs": xs, "statuses": [s["status"] for s in summaries]}


def per_rhs_times(cfg: dict, n: int = 300) -> dict:
    """Seconds per right-hand-side evaluation: NumPy, torch eager, one trivial torch op."""
    prob = PaperProblem(cfg)
    y = prob.y0.copy()
    t0 = time.perf_counter()
    for _ in range(n):
        prob(0.3, y)
    numpy_s = (time.perf_counter() - t0) / n
    problem = build(cfg)
    L, y0 = problem.learner, problem.y0
    with torch.no_grad():
        for _ in range(10):
            L(0.3, y0)
        t0 = time.perf_counter()
        for _ in range(n):
            L(0.3, y0)
        eager_s = (time.perf_counter() - t0) / n
        a = torch.zeros(3, dtype=torch.float64)
        t0 = time.perf_counter()
        for _ in range(10 * n):
            torch.add(a, a)
        op_s = (time.perf_counter() - t0) / (10 * n)
    return {"numpy": numpy_s, "torch_eager": eager_s, "trivial_torch_op": op_s}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "paper_rho_pos.yaml"))
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds (the config's by default)")
    ap.add_argument("--members", type=int, default=64, help="batch size of (d)")
    ap.add_argument("--batch-duration", type=float, default=None,
                    help="simulated seconds of (d) and its SciPy runs (the run's duration by default)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1: every part on one core)")
    ap.add_argument("--baseline-runs", type=int, default=2,
                    help="SciPy runs that (d) is compared with (spread over the members; --members runs them all)")
    ap.add_argument("--reference-rtol", type=float, default=1e-10)
    ap.add_argument("--agreement", type=float, default=1e-3, help="relative deviation that ends the horizon")
    ap.add_argument("--no-compile", action="store_true", help="run (a) and (d) eagerly")
    ap.add_argument("--skip", default="", help="comma list of parts to skip: a,b,c,d")
    ap.add_argument("--json", default=None, help="write all results to this file")
    args = ap.parse_args(argv)

    torch.set_num_threads(args.threads)
    config_path = Path(args.config)
    overrides = [f"solver.compile={'false' if args.no_compile else 'true'}"]
    if args.duration is not None:
        overrides.append(f"duration={args.duration}")
    cfg = load(config_path, overrides)
    skip = set(filter(None, args.skip.split(",")))
    info = {"machine": machine(), "config": str(config_path), "duration": cfg["duration"],
            "rtol": cfg["solver"]["rtol"], "atol": cfg["solver"]["atol"], "compile": not args.no_compile}
    print(f"# {info['machine']['cpu']}, {info['machine']['cores']} cores, torch {torch.__version__}, "
          f"threads {torch.get_num_threads()}")
    print(f"# {config_path.name}: {cfg['duration']:g} s, rtol {cfg['solver']['rtol']:g}, atol {cfg['solver']['atol']:g}")
    t = sample_times(cfg)
    res: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print("reference (our dopri5, rtol %g) ..." % args.reference_rtol, flush=True)
        x_ref, res["reference"] = reference(cfg, args.reference_rtol)
        if "a" not in skip:
            if not args.no_compile:  # fill the on-disk compile cache; its cost is reported apart
                warm = copy.deepcopy(cfg)
                warm["duration"] = 2 * cfg["logging"]["every"]
                t0 = time.perf_counter()
                train(warm, tmp / "warmup", progress=False)
                res["compile_first_run"] = time.perf_counter() - t0
            print("(a) train ...", flush=True)
            res["a"] = run_train(cfg, tmp / "a")
        if "b" not in skip:
            print("(b) NumPy + SciPy ...", flush=True)
            res["b"] = run_scipy(cfg)
        if "c" not in skip:
            print("(c) torchdiffeq ...", flush=True)
            res["c"] = run_torchdiffeq(cfg)
            if res["c"] is None:
                print("    torchdiffeq is not installed (pip install '.[bench]'): skipped")
                del res["c"]
        if "d" not in skip:
            pairs = batch_members(cfg, args.members)
            bd = cfg["duration"] if args.batch_duration is None else args.batch_duration
            if not args.no_compile:  # fill the on-disk cache with the per-member step's graph
                t0 = time.perf_counter()
                run_batch(config_path, overrides + [f"duration={2 * cfg['logging']['every']}"], pairs, tmp / "d_warmup")
                res["compile_first_batch"] = time.perf_counter() - t0
            print(f"(d) batch of {len(pairs)}, {bd:g} s ...", flush=True)
            res["d"] = run_batch(config_path, overrides + [f"duration={bd}"], pairs, tmp / "d")
            picks = np.unique(np.linspace(0, len(pairs) - 1, max(1, args.baseline_runs)).round().astype(int))
            runs = []
            for i in picks:
                c = copy.deepcopy(cfg)
                c["plant"]["slip"], c["critic"]["eta_c"], c["duration"] = pairs[i] + (bd,)
                r = run_scipy(c)
                runs.append({"member": int(i), "slip": pairs[i][0], "eta_c": pairs[i][1], "wall": r["wall"], "nfev": r["nfev"]})
            res["d"]["duration"] = bd
            res["d"]["scipy_per_member"] = float(np.mean([r["wall"] for r in runs]))
            res["d"]["scipy_runs"] = runs

    # accuracy first
    print("\n## Agreement with the reference (plant state at the sample times)")
    print("| run | max deviation | followed until (s) | max deviation until then |\n|---|---|---|---|")
    acc = {}
    for key, label in (("a", "(a) mwmr-torch train"), ("b", "(b) NumPy + SciPy RK45"), ("c", "(c) torchdiffeq dopri5")):
        if key in res:
            acc[key] = agreement(res[key]["x"], x_ref, t, args.agreement)
            a = acc[key]
            print(f"| {label} | {a['max_dev']:.3g} | {a['horizon']:.2f} | {a['max_dev_within_horizon']:.3g} |")
    horizons = [v["horizon"] for v in acc.values()]
    matched = bool(horizons) and max(horizons) - min(horizons) <= 0.1 * max(max(horizons), 1e-9) + 2 * cfg["logging"]["every"]
    print(f"matched accuracy: {'yes' if matched else 'NO'} (horizons within 10 % of each other)")

    print("\n## Times")
    print("| run | wall (s) | RHS evaluations | wall per RHS (µs) | speed-up of (a) |\n|---|---|---|---|---|")
    for key, label in (("a", "(a) mwmr-torch train"), ("b", "(b) NumPy + SciPy RK45"), ("c", "(c) torchdiffeq dopri5")):
        if key in res:
            r = res[key]
            ratio = res[key]["wall"] / res["a"]["wall"] if "a" in res else float("nan")
            print(f"| {label} | {r['wall']:.2f} | {r['nfev']} | {1e6 * r['wall'] / r['nfev']:.1f} | {ratio:.2f}× |")
    if "compile_first_run" in res:
        print(f"first run of the day (compiling, filling the cache): {res['compile_first_run']:.1f} s extra "
              "(later runs load the compiled step from the on-disk cache; included in (a))")
    if "d" in res:
        d = res["d"]
        per = d["wall"] / d["members"]
        mn = np.array(d["member_nfev"])
        print(f"\n(d) batch of {d['members']} ({d['duration']:g} s simulated): {d['wall']:.1f} s in all, {per:.2f} s per member, "
              f"{d['nfev']} member RHS evaluations (each member its own steps: {mn.min()}–{mn.max()}, mean {mn.mean():.0f}); "
              f"statuses {sorted(set(d['statuses']))}")
        for r in d["scipy_runs"][:8]:
            print(f"    SciPy member {r['member']} (slip {r['slip']:+.3f}, ηc {r['eta_c']:.3g}): {r['wall']:.2f} s, "
                  f"{r['nfev']} RHS (the batch's member: {d['member_nfev'][r['member']]} RHS)")
        if len(d["scipy_runs"]) > 8:
            print(f"    ... {len(d['scipy_runs']) - 8} more SciPy members")
        sn = np.array([r["nfev"] for r in d["scipy_runs"]])
        whole = len(d["scipy_runs"]) == d["members"]
        print(f"    NumPy + SciPy: {d['scipy_per_member']:.2f} s per member, mean {sn.mean():.0f} RHS "
              f"({'every member run' if whole else f'mean of {len(sn)} runs, extrapolated'}: "
              f"{d['scipy_per_member'] * d['members']:.0f} s for the batch)")
        print(f"    per-member speed-up of the batch over SciPy: {d['scipy_per_member'] / per:.1f}×")
        if "compile_first_batch" in res:
            print(f"    first batch run (compiling the per-member step, filling the cache): {res['compile_first_batch']:.1f} s, "
                  "not included; loading the compiled step again is included")
        d["per_member"] = per

    print("\n## One right-hand-side evaluation (B = 1)")
    ops = op_count(cfg)
    rhs = per_rhs_times(cfg)
    res["ops"], res["rhs"] = ops, rhs
    lower_dispatch = ops["aten_calls"] * rhs["trivial_torch_op"]
    lower_arith = ops["elements_written"] / 3e9  # ≥ 1 operation per written element at ≤ 3 GHz, 1 core
    print(f"NumPy {1e6 * rhs['numpy']:.1f} µs; torch eager {1e6 * rhs['torch_eager']:.1f} µs "
          f"({ops['aten_calls']} aten calls × {1e6 * rhs['trivial_torch_op']:.2f} µs per trivial op = "
          f"{1e6 * lower_dispatch:.1f} µs dispatch floor)")
    print(f"arithmetic floor: {ops['elements_written']} elements written → ≥ {1e6 * lower_arith:.1f} µs")
    if "a" in res:
        per_rhs_a = res["a"]["wall"] / res["a"]["nfev"]
        print(f"(a) whole run per RHS evaluation: {1e6 * per_rhs_a:.1f} µs "
              f"= {per_rhs_a / lower_arith:.0f}× the arithmetic floor")
    if args.json:
        out = {k: {kk: vv for kk, vv in v.items() if kk not in ("x", "xs")} if isinstance(v, dict) else v
               for k, v in res.items()}
        Path(args.json).write_text(json.dumps({"info": info, "results": out, "agreement": acc, "matched": matched},
                                              indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
