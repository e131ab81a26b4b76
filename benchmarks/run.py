"""Benchmark: is mwmr-torch fast by default? Whole processes, default settings, ratios.

    python benchmarks/run.py                  # every target (~15 min on the 2-core machine)
    python benchmarks/run.py --quick          # every target, short runs (~3 min; the smoke test)
    python benchmarks/run.py --only a,c --json bench.json

Every row runs a ``mwmr-torch`` command as a user types it (a fresh process, the config's
defaults) and a NumPy + SciPy script of the same equations at the same tolerances
(benchmarks/numpy_baseline.py, benchmarks/numpy_regulation.py: fresh processes without
torch, RK45 = the same Dormand–Prince pair), and prints both times with their right-hand-side
counts, the ratio and the target:

  (a) the paper's config (30 s, 150 s) and repro_rho_pos (150 s): ≤ 0.5× SciPy;
  (b) the regulation examples (VL2010 nonlinear, F-16), 100 s: ≤ 1.0× SciPy, judged by the
      time inside the run (``wall_seconds``) against the script's solve (start-up alone is
      above the whole SciPy process here; the whole-process ratio is printed beside it);
  (c) the paper's config, 30 s, on a fresh machine (empty caches, compiling included): ≤ 1.5×,
      printed with the compile's own time (``loop_compile_seconds``) and the first run without it;
  (d) a sweep of 64 members (8 slips × 8 critic gains on repro_rho_pos, 10 s; its 64 run
      folders and TensorBoard logs included) against SciPy run member after member: ≥ 10×
      cheaper per member;
  (e) on a GPU, (d) and 1,024 members (reported as not measured where there is none);
  (r) the research configs (optimal_q1: 147 terms, optimal_q1_deep: 273, 30 extrapolation
      points redrawn at every logging time) against benchmarks/numpy_research.py: the whole run
      ≤ 0.5× the script's, and our all-in cost per evaluation (wall_seconds / nfev) ≤ 2× the
      NumPy floor of one evaluation's dominant linear algebra (ΓS, (ΓS)ᵀ(ΓS), SᵀŴ), measured
      in the same run; Ŵc at the end compared.

Then issue 37's targets, each beside what it is judged against: the main job's time inside
the run ≤ 0.25× the script's solve, VL2010's and the F-16's ≤ 0.5×, the research configs'
all-in cost ≤ 1.5× the method floor (a Dopri5 step around the GEMM floor's products alone,
NumPy, one thread, timed in a fresh process after the run; ``python benchmarks/floor.py CONFIG
--all-in`` alternates the two in one process, the figure to quote), the 64-member sweep ≥ 15×
cheaper per member than SciPy member after member, on the machine's cores and on one
(``MWMR_TORCH_WORKERS=1 MWMR_TORCH_THREADS=1``: one process, one thread; timed after a
first run of its own, whose batch of 64 rows keys a package of its own).

The mwmr-torch times are the second run of each command (the compiled loop and torch's
caches warm, as any run after the first, started once every compile the first one left
behind has ended), except (c). The caches are the benchmark's own
(fresh folders), so the first runs are first runs. Beside each run: how far the two
solutions agree (the plant states at the logging times), and the arithmetic floor (the
elements one eager right-hand side writes × nfev, at one operation each, 3 GHz).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from mwmr_torch.core.config import load  # noqa: E402

#: (target, label, config, overrides, goal ratio, short duration for --quick)
RUNS = [
    ("a", "paper ρ = +0.1, 30 s", "paper_rho_pos.yaml", ["duration=30"], 0.5, 3.0),
    ("a", "paper ρ = +0.1, 150 s", "paper_rho_pos.yaml", [], 0.5, 3.0),
    ("a", "repro_rho_pos, 150 s", "repro_rho_pos.yaml", [], 0.5, 3.0),
    # not the default for a single run (auto takes the whole-step body from 200 member-seconds): what it gives
    ("a", "paper ρ = +0.1, 150 s, solver.loop=step", "paper_rho_pos.yaml", ["solver.loop=step"], 0.5, 3.0),
    ("a", "repro_rho_pos, 150 s, solver.loop=step", "repro_rho_pos.yaml", ["solver.loop=step"], 0.5, 3.0),
    ("b", "VL2010 nonlinear, 100 s", "vl2010_nonlinear.yaml", [], 1.0, 10.0),
    ("b", "F-16 (VL2010 linear), 100 s", "vl2010_linear_f16.yaml", [], 1.0, 10.0),
]
#: (label, config, short duration for --quick): the research configs against benchmarks/numpy_research.py
RESEARCH = [
    ("optimal_q1 (147 terms, 30 points), 150 s", "optimal_q1.yaml", 3.0),
    ("optimal_q1_deep (273 terms, 30 points), 150 s", "optimal_q1_deep.yaml", 3.0),
]
#: targets of the research rows: whole run against the script; all-in per evaluation against the GEMM floor
RESEARCH_GOAL, FLOOR_GOAL = 0.5, 2.0
#: issue 37's targets: the main job inside the run against the script's solve, the regulation
#: examples the same, the research configs' all-in against the method floor, the sweep per member
MAIN_INSIDE_GOAL, SMALL_INSIDE_GOAL, METHOD_GOAL, SWEEP_GOAL = 0.25, 0.5, 1.5, 1 / 15
MAIN_JOB = "repro_rho_pos.yaml"
SLIPS = [-0.2, -0.15, -0.1, -0.05, 0.0, 0.05, 0.1, 0.2]
GAINS = [2.0, 3.0, 4.0, 5.0, 6.37, 8.0, 10.0, 12.0]


def machine() -> dict:
    """CPU model, cores, versions, GPU (no arguments)."""
    model = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import scipy
    return {"cpu": model, "cores": os.cpu_count(), "python": platform.python_version(), "torch": torch.__version__,
            "numpy": np.__version__, "scipy": scipy.__version__,
            "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}


def timed(cmd: list[str], env: dict, cwd: Path) -> float:
    """Wall seconds of a fresh process; its failure stops the benchmark with its stderr."""
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode not in (0, 1):  # 1: a run that diverged, still a result
        sys.exit(f"benchmark command failed ({r.returncode}): {' '.join(cmd)}\n{r.stderr[-3000:]}")
    return wall


def ours(args: list[str], env: dict, out: Path) -> tuple[float, Path]:
    """``mwmr-torch ARGS --out OUT`` (a fresh folder); (wall, the new run or sweep folder)."""
    out.mkdir(parents=True, exist_ok=True)
    before = set(out.iterdir())
    wall = timed([sys.executable, "-m", "mwmr_torch.cli", *args, "--out", str(out), "--no-progress"], env, out)
    (new,) = set(out.iterdir()) - before
    return wall, new


def compiles_ended(env: dict, limit: float = 600.0) -> None:
    """Wait until no compile that a run left behind runs in the benchmark's cache (the one
    beside a run, and the whole-step body that follows it), so that the timed run is "a run
    after the first" on a quiet machine, whatever the first run left compiling."""
    from mwmr_torch.solvers.compiled.background import BESIDE_LOCK, UPGRADE_LOCK, wait_lock

    loops = Path(env["MWMR_TORCH_CACHE"]) / "loops"
    deadline = time.monotonic() + limit
    for name in (BESIDE_LOCK, UPGRADE_LOCK):  # the one beside a run hands over to the other
        if (loops / name).exists():
            fd, _ = wait_lock(loops / name, deadline, poll=1.0)
            if fd is not None:
                os.close(fd)


def baseline_script(cfg: dict) -> str:
    """The NumPy + SciPy script of a resolved config's equations (its file name in benchmarks/)."""
    return "numpy_regulation.py" if cfg["task"]["kind"] == "regulation" else "numpy_baseline.py"


def scipy_run(cfgs: list[dict], script: str, env: dict, tmp: Path) -> tuple[float, dict]:
    """The NumPy + SciPy script on resolved configs (one process, member after member)."""
    src, dst = tmp / f"cfg-{time.monotonic_ns()}.json", tmp / f"out-{time.monotonic_ns()}.json"
    src.write_text(json.dumps(cfgs, default=float))
    wall = timed([sys.executable, str(ROOT / "benchmarks" / script), str(src), str(dst)], env, tmp)
    return wall, json.loads(dst.read_text())


def agreement(x: np.ndarray, y: np.ndarray, every: float) -> tuple[float, float]:
    """(the time up to which two plant trajectories ``(T, n)`` agree to 1e-3·(1 + |x|), the
    largest difference until then)."""
    n = min(len(x), len(y))
    dev = np.abs(x[:n] - y[:n]).max(-1)
    over = np.nonzero(dev > 1e-3 * (1 + np.abs(x[:n]).max(-1)))[0]
    k = int(over[0]) if len(over) else n
    return (k - 1) * every, float(dev[:k].max()) if k else float("nan")


def op_count(cfg: dict) -> dict:
    """Operations of one eager right-hand-side evaluation of the config's first member: aten
    calls and the elements they write, i.e. a lower bound on arithmetic (each written element
    costs at least one operation)."""
    from torch.utils._python_dispatch import TorchDispatchMode

    from mwmr_torch.engine.problem import build

    class Count(TorchDispatchMode):
        calls, elements = 0, 0

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            out = func(*args, **(kwargs or {}))
            Count.calls += 1
            for o in (out if isinstance(out, (tuple, list)) else (out,)):
                if isinstance(o, torch.Tensor):
                    Count.elements += o.numel()
            return out

    problem = build(cfg)
    with torch.no_grad(), Count():
        problem.learner(0.3, problem.y0)
    B = problem.y0.shape[0]
    return {"aten_calls": Count.calls, "elements_written": Count.elements // B}


def floor_seconds(cfg: dict, nfev: int) -> float:
    """nfev × (elements one eager right-hand side writes) / 3e9: a lower bound at one
    operation per written element on one 3-GHz core."""
    return nfev * op_count(cfg)["elements_written"] / 3e9


def startup(env: dict, tmp: Path, code: str, repeat: int = 3) -> float:
    """The shortest wall time of ``repeat`` fresh processes that only import (``code``): the
    part of every whole-process time that no work inside the run can remove."""
    return min(timed([sys.executable, "-c", code], env, tmp) for _ in range(repeat))


#: what each side imports before its first step: our CLI (torch with it), the baseline's NumPy and SciPy
STARTUP = {"ours": "import mwmr_torch.cli", "scipy": "import numpy, scipy.integrate"}


def single(label, target, config, overrides, goal, env, tmp, cold=False) -> dict:
    """One config: SciPy once, ours twice (the second timed; the first is (c) when cold)."""
    path = ROOT / "configs" / config
    cfg = load(path, overrides)
    script = baseline_script(cfg)
    s_wall, s_out = scipy_run([cfg], script, env, tmp)
    sets = [a for o in overrides for a in ("--set", o)]
    first, run1 = ours(["train", str(path), *sets], env, tmp / "ours")
    compiles_ended(env)
    wall, run = ours(["train", str(path), *sets], env, tmp / "ours")
    summary = json.loads((run / "summary.json").read_text())
    n = len(s_out["x"][0])  # the plant's states, as the baseline wrote them
    x = np.load(run / "trajectory.npz")["x"][:, 0, :n]
    horizon, dev = agreement(x, np.asarray(s_out["x"])[:, :n], cfg["logging"]["every"])
    row = {"target": target, "run": label, "ours": wall, "ours_first": first, "nfev": summary["nfev"],
           "status": summary["status"], "scipy": s_wall, "scipy_nfev": s_out["nfev"][0], "goal": goal,
           "agree_until": horizon, "duration": cfg["duration"], "max_dev_until": dev,
           "floor": floor_seconds(cfg, summary["nfev"]), "in_run": summary["wall_seconds"],
           "scipy_in_run": s_out["seconds"][0], "loop": summary.get("loop"), "loop_body": summary.get("loop_body"),
           "config": config, "overrides": list(overrides)}
    row["ratio"] = wall / s_wall
    if target == "b":  # small examples: judged by the time inside the run against SciPy's solve (issue 23, 7)
        row["ratio"], row["whole_ratio"] = row["in_run"] / row["scipy_in_run"], row["ratio"]
    if cold:
        first_summary = json.loads((run1 / "summary.json").read_text())
        compile_s = first_summary.get("loop_compile_seconds") or 0.0
        # the first run judged by the compile's own time: the first run less the warm one, against the compile
        row["cold"] = {"target": "c", "run": label + ", empty caches", "ours": first, "scipy": s_wall,
                       "ratio": first / s_wall, "goal": 1.5, "nfev": first_summary["nfev"],
                       "scipy_nfev": s_out["nfev"][0], "compile_seconds": compile_s,
                       "first_less_compile": first - compile_s, "ratio_less_compile": (first - compile_s) / s_wall}
    return row


def batch(env, tmp, duration, quick) -> dict:
    """(d): the 64-member sweep against SciPy member after member."""
    slips, gains = (SLIPS[::4], GAINS[::4]) if quick else (SLIPS, GAINS)
    base = ROOT / "configs" / "repro_rho_pos.yaml"
    spec = {"name": "bench_sweep", "base": str(base), "set": {"duration": duration},
            "grid": {"plant.slip": slips, "critic.eta_c": gains}}
    (tmp / "sweep.yaml").write_text(yaml.safe_dump(spec))
    first, _ = ours(["sweep", str(tmp / "sweep.yaml")], env, tmp / "sweeps")
    compiles_ended(env)
    wall, folder = ours(["sweep", str(tmp / "sweep.yaml")], env, tmp / "sweeps")
    # one process stepping on one thread: its batch of 64 rows keys a package of its own (a state
    # of ≥ 10⁵ entries compiles with the compiler's threads, the halves of 32 with one), so it
    # runs once first as well
    one = dict(env, MWMR_TORCH_WORKERS="1", MWMR_TORCH_THREADS="1")
    ours(["sweep", str(tmp / "sweep.yaml")], one, tmp / "sweeps")
    compiles_ended(env)
    one_core, _ = ours(["sweep", str(tmp / "sweep.yaml")], one, tmp / "sweeps")
    runs = sorted(p for p in folder.iterdir() if (p / "summary.json").exists())
    nfev = [json.loads((r / "summary.json").read_text())["nfev"] for r in runs]
    cfgs = [load(base, [f"duration={duration}", f"plant.slip={s}", f"critic.eta_c={g}"]) for s in slips for g in gains]
    s_wall, s_out = scipy_run(cfgs, "numpy_baseline.py", env, tmp)
    m = len(cfgs)
    return {"target": "d", "run": f"sweep of {m} (repro_rho_pos, {duration:g} s)", "members": m, "ours": wall,
            "nfev": int(sum(nfev)), "scipy": s_wall, "scipy_nfev": int(sum(s_out["nfev"])),
            "ratio": wall / s_wall, "goal": 0.1, "per_member": wall / m, "ours_first": first, "scipy_per_member": s_wall / m,
            "ours_one_core": one_core,
            "folders": len(runs), "tb_logs": sum(1 for r in runs if list(r.glob("events.out.tfevents*")))}


def research_data(cfg: dict, path: Path) -> None:
    """What a research config leaves to a draw or a fit, as data for numpy_research.py: the
    basis (exponents and coefficients, or the deep basis' network), the initial weights, every
    logging interval's extrapolation points, the orbit's reference states."""
    from mwmr_torch.engine.problem import build

    L = build(cfg).learner
    b, x = L.basis, L.extrapolation
    data = {"Wc0": L.critic.W[0].numpy(), "Wa0": L.actor.W[0].numpy(), "half_widths": x.half_widths.numpy()}
    if hasattr(b, "exponents"):
        data.update(exponents=b.exponents.numpy(), coefficients=b.coefficients.numpy())
    else:
        lin = [m for m in b.h if isinstance(m, torch.nn.Linear)]
        data.update(layers=len(lin), linear=b.linear, **{f"W{k}": m.weight.numpy() for k, m in enumerate(lin)},
                    **{f"b{k}": m.bias.numpy() for k, m in enumerate(lin)})
    n = int(round(cfg["duration"] / cfg["logging"]["every"])) + 1
    draws = [x.draw(k) for k in range(n)]
    data["units"] = np.stack([u.numpy() for u, _ in draws])
    data["rows"] = np.stack([r.numpy() for _, r in draws]) if x.orbit is not None else np.zeros((n, x.K), int)
    if x.orbit is not None:
        data["orbit"] = x.orbit.numpy()
    np.savez(path, **data)


#: a floor timed in a fresh process with NumPy on one thread (benchmarks/floor.py's callables)
FLOOR_PROGRAM = """
import sys
sys.path.insert(0, sys.argv[4])
import floor
f = getattr(floor, sys.argv[1])(int(sys.argv[2]), int(sys.argv[3]))
# evaluations a call, warm-up calls, timed calls, repeats (the shortest kept)
per, warm, n, repeats = {"gemm_floor": (1, 50, 2000, 1), "method_floor": (6, 0, 200, 5)}[sys.argv[1]]
for _ in range(warm): f()
print(min(floor.per_call(f, n) for _ in range(repeats)) / per)
"""


def _numpy_floor(which: str, N: int, P: int, env: dict, tmp: Path) -> float:
    """Seconds per evaluation of floor.py's ``which`` for N terms and P points, in a fresh
    process with NumPy on one thread."""
    one = dict(env, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", FLOOR_PROGRAM, which, str(N), str(P), str(Path(__file__).resolve().parent)],
                         env=one, cwd=tmp, capture_output=True, text=True, check=True)
    return float(out.stdout.strip())


def gemm_floor(N: int, P: int, env: dict, tmp: Path) -> float:
    """Seconds NumPy (one thread) takes for one evaluation's dominant linear algebra alone —
    ΓS, (ΓS)ᵀ(ΓS), SᵀŴ for N terms and P = 1 + K points: the floor of item 2 of issue 23
    (benchmarks/floor.py's ``gemm_floor``, 2,000 calls after 50)."""
    return _numpy_floor("gemm_floor", N, P, env, tmp)


def method_floor(N: int, P: int, env: dict, tmp: Path) -> float:
    """Seconds NumPy (one thread) takes per evaluation of a Dopri5 step of the learner's whole
    state whose right-hand side is :func:`gemm_floor`'s arithmetic alone (benchmarks/floor.py):
    what the method itself adds to the GEMMs (stage combinations, the error norm); the
    shortest of five times 200 steps."""
    return _numpy_floor("method_floor", N, P, env, tmp)


def research(label, config, env, tmp, quick, short) -> dict:
    """A research config: ours twice (the second timed) against numpy_research.py, Ŵc(T)
    compared, and our all-in cost per evaluation against the GEMM floor measured now."""
    path = ROOT / "configs" / config
    overrides = [f"duration={short}"] if quick else []
    if quick:
        label = label.rsplit(",", 1)[0] + f", {short:g} s (quick)"
    cfg = load(path, overrides)
    data = tmp / f"research-{config}.npz"
    research_data(cfg, data)
    s_wall, s_out = scipy_run([dict(cfg, _data=str(data))], "numpy_research.py", env, tmp)
    sets = [a for o in overrides for a in ("--set", o)]
    first, _ = ours(["train", str(path), *sets], env, tmp / "ours")
    compiles_ended(env)
    wall, run = ours(["train", str(path), *sets], env, tmp / "ours")
    summary = json.loads((run / "summary.json").read_text())
    Wc, Wc_s = np.asarray(summary["critic_weights"]), np.asarray(s_out["Wc"])
    x = np.load(run / "trajectory.npz")["x"][:, 0, :6]
    horizon, dev = agreement(x, np.asarray(s_out["x"])[:, :6], cfg["logging"]["every"])
    N, K = len(Wc), cfg["critic"]["extrapolation"]["points"]
    floor, method = gemm_floor(N, K + 1, env, tmp), method_floor(N, K + 1, env, tmp)
    per_eval = summary["wall_seconds"] / summary["nfev"]
    return {"target": "r", "run": label, "ours": wall, "ours_first": first, "nfev": summary["nfev"],
            "status": summary["status"], "scipy": s_wall, "scipy_nfev": s_out["nfev"][0], "goal": RESEARCH_GOAL,
            "ratio": wall / s_wall, "in_run": summary["wall_seconds"], "scipy_in_run": s_out["seconds"][0],
            "loop": summary.get("loop"), "loop_body": summary.get("loop_body"), "loop_reason": summary.get("loop_reason"),
            "per_eval": per_eval, "scipy_per_eval": s_out["seconds"][0] / s_out["nfev"][0], "floor": floor,
            "floor_ratio": per_eval / floor, "floor_goal": FLOOR_GOAL, "method_floor": method,
            "method_ratio": per_eval / method,
            "Wc_max_dev": float(np.abs(Wc - Wc_s).max()), "Wc_max": float(np.abs(Wc_s).max()),
            "agree_until": horizon, "max_dev_until": dev, "duration": cfg["duration"], "terms": N, "points": K}


def table_row(r: dict) -> str:
    """The summary table's row of a result (and whether its goal is met, into ``r``)."""
    goal = f"≥ {1 / r['goal']:.0f}× cheaper" if r["target"] == "d" else f"≤ {r['goal']:g}×"
    ratio = f"{1 / r['ratio']:.1f}× cheaper" if r["target"] == "d" else f"{r['ratio']:.2f}×"
    r["met"] = r["ratio"] <= r["goal"]
    return (f"| ({r['target']}) | {r['run']} | {r['ours']:.2f} | {r['nfev']} | {r['scipy']:.2f} | {r['scipy_nfev']} | "
            f"{ratio} | {goal} | {'yes' if r['met'] else 'NO'} |")


def details(r: dict) -> str:
    """What a result's table row leaves out."""
    if r["target"] == "d":
        return (f"(d) {r['per_member']:.3f} s per member (SciPy {r['scipy_per_member']:.3f} s; one worker "
                f"{r['ours_one_core'] / r['members']:.3f} s), {r['folders']} run "
                f"folders, {r['tb_logs']} TensorBoard logs; first run {r['ours_first']:.1f} s")
    if r["target"] == "r":
        return (f"(r) {r['run']}: {r['loop']} loop ({r['loop_body'] or r['loop_reason']}); all-in "
                f"{r['per_eval'] * 1e3:.3f} ms per evaluation = {r['floor_ratio']:.1f}× the NumPy GEMM floor "
                f"{r['floor'] * 1e3:.3f} ms (goal ≤ {r['floor_goal']:g}×: "
                f"{'yes' if r['floor_ratio'] <= r['floor_goal'] else 'NO'}), "
                f"{r['method_ratio']:.1f}× the method floor {r['method_floor'] * 1e3:.3f} ms (a Dopri5 step around "
                f"those GEMMs alone, benchmarks/floor.py); SciPy {r['scipy_per_eval'] * 1e3:.3f} ms per evaluation; "
                f"inside the runs {r['in_run']:.2f} s vs "
                f"{r['scipy_in_run']:.2f} s; Ŵc(T) differs by {r['Wc_max_dev']:.2g} (|Ŵc| ≤ {r['Wc_max']:.3g}); "
                f"plant states agree until t = {r['agree_until']:.2f} s ({r['max_dev_until']:.2g}); "
                f"first run (compiling) {r['ours_first']:.1f} s; {r['status']}")
    if "agree_until" not in r:
        return (f"({r['target']}) {r['run']}: compiling included; the compile itself {r['compile_seconds']:.1f} s, "
                f"the first run without it {r['first_less_compile']:.2f} s = {r['ratio_less_compile']:.2f}× SciPy")
    return (f"({r['target']}) {r['run']}: the two solutions agree until t = {r['agree_until']:.2f} s of "
            f"{r['duration']:g} (largest difference until then {r['max_dev_until']:.2g}); arithmetic floor of "
            f"our {r['nfev']} evaluations {r['floor']:.3f} s; first run {r['ours_first']:.1f} s; {r['status']}; "
            f"{r['in_run']:.2f} s inside the run against SciPy's solve {r['scipy_in_run']:.2f} s "
            f"({r['in_run'] / r['scipy_in_run']:.2f}×{', the ratio judged' if r['target'] == 'b' else ''}); "
            f"{r['loop']} loop {r['loop_body'] or ''}; start-up alone {r['startup']:.2f} s against SciPy's "
            f"{r['scipy_startup']:.2f} s, so no work done faster gives below {r['startup'] / r['scipy']:.2f}×")


def issue37(rows: list[dict]) -> list[dict]:
    """Issue 37's verdicts on the rows measured: ``{run, measure, ours, against, ratio, goal,
    met}`` each, ratios ours over what it is judged against (the sweep's: SciPy's time per
    member over ours, as "cheaper")."""
    out = []

    def verdict(r, measure, ours, against, ratio, goal):
        out.append({"target": r["target"], "run": r["run"], "measure": measure, "ours": ours, "against": against,
                    "ratio": ratio, "goal": goal, "met": ratio <= goal})
    for r in rows:
        if r["target"] == "a" and r.get("config") == MAIN_JOB and \
                not [o for o in r.get("overrides", []) if not o.startswith("duration=")]:  # as the README runs it
            verdict(r, "inside the run / the script's solve (s)", r["in_run"], r["scipy_in_run"],
                    r["in_run"] / r["scipy_in_run"], MAIN_INSIDE_GOAL)
        elif r["target"] == "b":
            verdict(r, "inside the run / the script's solve (s)", r["in_run"], r["scipy_in_run"],
                    r["in_run"] / r["scipy_in_run"], SMALL_INSIDE_GOAL)
        elif r["target"] == "r":
            verdict(r, "all-in / the method floor (ms an evaluation)", r["per_eval"] * 1e3, r["method_floor"] * 1e3,
                    r["method_ratio"], METHOD_GOAL)
        elif r["target"] == "d":
            for cores, wall in (("the machine's cores", r["ours"]), ("one worker, one thread", r.get("ours_one_core"))):
                if wall is not None:
                    verdict(r, f"s a member, {cores} / SciPy's", wall / r["members"], r["scipy_per_member"],
                            wall / r["scipy"], SWEEP_GOAL)
    return out


def issue37_row(v: dict) -> str:
    """A line of the issue-37 table."""
    cheaper = v["target"] == "d"
    ratio = f"{1 / v['ratio']:.1f}× cheaper" if cheaper else f"{v['ratio']:.2f}×"
    goal = f"≥ {1 / v['goal']:.0f}× cheaper" if cheaper else f"≤ {v['goal']:g}×"
    return (f"| ({v['target']}) | {v['run']} | {v['measure']} | {v['ours']:.3f} | {v['against']:.3f} | {ratio} | "
            f"{goal} | {'yes' if v['met'] else 'NO'} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="short runs and a 4-member sweep (a smoke test)")
    ap.add_argument("--only", default="a,b,c,d,e,r", help="comma list of targets (r: the research configs)")
    ap.add_argument("--json", default=None, help="write every number to this file")
    args = ap.parse_args(argv)
    only = set(args.only.split(","))
    info = machine()
    print(f"# {info['cpu']}, {info['cores']} cores, torch {info['torch']}, NumPy {info['numpy']}, SciPy {info['scipy']}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        env = dict(os.environ, MWMR_TORCH_CACHE=str(tmp / "cache"), TORCHINDUCTOR_CACHE_DIR=str(tmp / "inductor"),
                   PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        env.pop("MWMR_TORCH_PROGRAM_CACHE", None)  # empty caches: the packages kept by program too
        floors = (startup(env, tmp, STARTUP["ours"]), startup(env, tmp, STARTUP["scipy"]))
        print(f"# start-up alone (fresh processes that only import): ours {floors[0]:.2f} s, "
              f"NumPy + SciPy {floors[1]:.2f} s", flush=True)
        for i, (target, label, config, overrides, goal, short) in enumerate(RUNS):
            cold = i == 0  # the paper's 30 s, first of all: its first run is (c)
            if target not in only and not (cold and "c" in only):
                continue
            if args.quick:
                overrides = [o for o in overrides if not o.startswith("duration=")] + [f"duration={short}"]
                label = label.rsplit(",", 1)[0] + f", {short:g} s (quick)"
            print(f"{label} ...", flush=True)
            row = single(label, target, config, overrides, goal, env, tmp, cold=cold)
            row["startup"], row["scipy_startup"] = floors
            for r in (row if target in only else None, row.pop("cold", None) if "c" in only else None):
                if r is not None:
                    rows.append(r)
                    print("   ", table_row(r), flush=True)
        if "r" in only:
            for label, config, short in RESEARCH:
                print(f"{label} ...", flush=True)
                rows.append(research(label, config, env, tmp, args.quick, short))
                print("   ", table_row(rows[-1]), flush=True)
        if "d" in only:
            print("sweep ...", flush=True)
            rows.append(batch(env, tmp, 1.0 if args.quick else 10.0, args.quick))
            print("   ", table_row(rows[-1]), flush=True)
    print("\n| target | run | mwmr-torch (s) | nfev | NumPy + SciPy (s) | nfev | ratio | goal | met |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(table_row(r))
    print()
    for r in rows:
        print(details(r))
    verdicts = issue37(rows)
    if verdicts:
        print("\nissue 37's targets\n\n| target | run | measured | ours | against | ratio | goal | met |")
        print("|---|---|---|---|---|---|---|---|")
        for v in verdicts:
            print(issue37_row(v))
    if "e" in only:
        print("(e) " + (f"GPU {info['gpu']}: not measured by this script yet" if info["gpu"] else
                        "no GPU on this machine: (e) not measured"))
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": info, "rows": rows, "issue37": verdicts}, indent=2,
                                              default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
