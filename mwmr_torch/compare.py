"""``mwmr-torch compare CONFIG.yaml``: the paper's Fig. 7 — the learned controller against
the actor–critic of [29], robust NN PD [36], backstepping, PD and LQR, on the same robot,
slip, reference, initial state and duration.

Fairness: every fixed-structure baseline gets its gains scaled by each of
:data:`GAIN_SCALES` (one batched simulation) and keeps the scale with the smallest paper
cost (14) over the run — each baseline is tuned for the criterion the paper optimises.

Writes, into a new run folder: ``comparison.json``, ``comparison.md``, ``fig7.png`` (control
input and tracking error per controller, shared axes) and one TensorBoard sub-run per
controller.
"""
from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import torch

from .build import build, matrix
from .checkpoint import CheckpointError, UnsafeCheckpoint
from .checkpoint import read as read_checkpoint
from .config import ConfigError
from .controllers import (BacksteppingController, FrozenPolicyController, LQRController, PDController,
                          RobustNNPDController)
from .runner import new_run_dir, write_json
from .tblog import RunLogger
from .solvers import StepSizeUnderflow

GAIN_SCALES = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
SAMPLE = 0.02  # s between samples for the metrics


def ac29_config(cfg: dict) -> dict:
    """The actor–critic of Kamalapurkar et al. [29] on the same learner: no discount, no
    λ_M, and the actor law Ŵ̇a = −ηa1(Ŵa − Ŵc) − ηa2Ŵa (ηa = 0 in (34)).

    Args:
        cfg: the resolved config.
    """
    c = copy.deepcopy(cfg)
    c["cost"]["discount"] = 0.0
    c["cost"]["lambda_m"] = {"kind": "none", "k": 0.0}
    c["actor"]["eta_a"] = 0.0
    c["actor"]["law"] = "modified"
    return c


def _record(t_grid, advance, sample):
    rows = [sample(0.0)]
    for t in t_grid[1:]:
        advance(t)
        rows.append(sample(t))
    return {k: np.stack([r[k] for r in rows]) for k in rows[0]}


def run_learner(cfg: dict, t_grid: np.ndarray) -> dict:
    """Online learning run sampled on t_grid: e ``(T, 3)``, τ, τ_r (member 0).

    Args:
        cfg: resolved config.
        t_grid: sample times.
    """
    p = build(cfg)
    L, solver = p.learner, p.solver
    box = {"st": solver.init(L, 0.0, p.y0)}

    def advance(t):
        box["st"] = solver.advance(L, box["st"], t)

    def sample(t):
        ev = L.evaluate(t, box["st"].y)
        return {"e": ev.z[0, :6].numpy(), "tau": ev.tau[0].numpy(), "tau_r": (ev.tau - ev.u)[0].numpy()}

    with torch.no_grad():
        out = _record(t_grid, advance, sample)
    out["nfev"] = box["st"].stats.nfev
    return out


def run_controller(controller, problem, t_grid: np.ndarray, batch: int = 1) -> dict:
    """A controller's batched closed loop on the simulated robot, sampled on t_grid:
    e ``(T, B, 6)``, τ, τ_r.

    Args:
        controller: a :class:`~mwmr_torch.controllers.TrackingController` (gains ``(B,)``).
        problem: the built problem (plant, task, initial state).
        t_grid: sample times.
        batch: B, the number of gain sets the controller holds.
    """
    L = problem.learner
    plant, task = L.plant, L.task
    B = batch
    x0 = problem.y0[:1, L.slices["x"]].expand(B, -1)
    xr0 = problem.y0[:1, L.slices["xr"]].expand(B, -1)
    y0 = torch.cat((x0, xr0, controller.initial_state(B)), -1)
    n = x0.shape[-1]

    def rhs(t, y):
        x, xr, c = y[:, :n], y[:, n:2 * n], y[:, 2 * n:]
        tau, dc = controller(t, x, xr, c)
        return torch.cat((plant.dynamics(x, tau), task.reference.h(xr), dc), -1)

    solver = problem.solver  # the config's solver.* settings, as for the learner
    box = {"st": solver.init(rhs, 0.0, y0)}

    def advance(t):
        st = box["st"] = solver.advance(rhs, box["st"], t)
        for b, (ts, _) in st.stopped.items():  # one gain set's step underflowed: as with a shared step, an error
            raise StepSizeUnderflow(ts, float(st.dt[b]))

    def sample(t):
        y = box["st"].y
        x, xr, c = y[:, :n], y[:, n:2 * n], y[:, 2 * n:]
        tau, _ = controller(t, x, xr, c)
        return {"e": (x - xr).numpy(), "tau": tau.numpy(), "tau_r": task.steady_state_control(xr).numpy()}

    with torch.no_grad():
        out = _record(t_grid, advance, sample)
    out["nfev"] = box["st"].stats.nfev
    return out


def metrics(t: np.ndarray, e: np.ndarray, tau: np.ndarray, tau_r: np.ndarray, cfg: dict) -> dict:
    """ISE, IAE, band over the last third, peak |τ| in the first second, ∫‖τ‖², cost (14).

    Args:
        t: times ``(T,)``.
        e: errors ``(T, 6)`` (position errors first).
        tau: torques ``(T, 3)``.
        tau_r: steady-state torques ``(T, 3)``.
        cfg: config (Q, R, discount, λ_M).
    """
    trap = np.trapezoid if hasattr(np, "trapezoid") else np.trapz
    eq = e[:, :3]
    Q = matrix(cfg["cost"]["Q"], 6, "cost.Q").numpy()
    R = matrix(cfg["cost"]["R"], 3, "cost.R").numpy()
    u = tau - tau_r
    lam = cfg["cost"]["lambda_m"]
    U = np.einsum("ti,ij,tj->t", e, Q, e) + np.einsum("ti,ij,tj->t", u, R, u)
    if lam["kind"] == "quadratic":
        U = U + lam["k"] * (e * e).sum(-1)
    late = t >= t[-1] * 2 / 3 - 1e-9
    first = t <= 1.0 + 1e-9
    return {
        "ISE": float(trap((eq * eq).sum(-1), t)),
        "IAE": float(trap(np.linalg.norm(eq, axis=-1), t)),
        "band_last_third": np.abs(eq[late]).max(0).tolist(),
        "band_abs_max": float(np.abs(eq[late]).max()),
        "peak_torque_first_second": float(np.abs(tau[first]).max()),
        "control_energy": float(trap((tau * tau).sum(-1), t)),
        "paper_cost": float(trap(np.exp(-cfg["cost"]["discount"] * t) * U, t)),
    }


def _baselines(task, cfg, scales):
    s = torch.tensor(scales, dtype=torch.float64)
    Q = matrix(cfg["cost"]["Q"], 6, "cost.Q").numpy()
    R = matrix(cfg["cost"]["R"], 3, "cost.R").numpy()
    return [
        ("robust NN PD [36]", RobustNNPDController(task, kd=10.0 * s), "kd = 10·s, Λ = 2, 20 tanh units, F = 5, κ = 0.1, k_r = 0.5"),
        ("backstepping", BacksteppingController(task, k1=2.0 * s, k2=5.0 * s), "k1 = 2·s, k2 = 5·s"),
        ("PD", PDController(task, kp=25.0 * s * s, kd=10.0 * s), "Kp = 25·s², Kd = 10·s"),
        ("LQR", LQRController(task, Q, R, scale=s), "LQR(Q, R) gain × s"),
    ]


def frozen_weights(run_dir: str | Path) -> list[float]:
    """Final actor weights Ŵa of a finished run (its ``summary.json``).

    Args:
        run_dir: a run folder.

    Raises:
        ConfigError: no readable summary with actor weights there.
    """
    path = Path(run_dir) / "summary.json"
    try:
        weights = json.loads(path.read_text())["actor_weights"]
    except (OSError, ValueError, KeyError, TypeError):
        raise ConfigError("", f"--frozen: {path} is missing or has no actor_weights") from None
    return weights


def trained_basis(run_dir: str | Path, basis):
    """The basis a run ended with: ``basis`` itself, or a copy holding the trained hidden
    layers that the run's checkpoint saved (``basis.train``).

    Args:
        run_dir: a run folder.
        basis: the config's basis.

    Raises:
        ConfigError: the saved layers do not fit the config's basis.
        UnsafeCheckpoint: the checkpoint holds more than tensors and plain data.
    """
    path = Path(run_dir) / "checkpoint.pt"
    try:
        extra = read_checkpoint(path).get("extra") if path.exists() else None
    except UnsafeCheckpoint:
        raise
    except CheckpointError:  # a damaged checkpoint: the summary's weights still apply
        extra = None
    if not extra or "trainer" not in extra:
        return basis
    trained = copy.deepcopy(basis)
    try:
        trained.load_state_dict(extra["trainer"]["basis"])
    except (RuntimeError, KeyError) as exc:
        raise ConfigError("basis", f"--frozen run's trained basis does not fit the config's: {exc}") from None
    return trained


def compare(cfg: dict, out_dir: str | Path = "runs", frozen: str | Path | None = None) -> Path:
    """Run every controller on the config's robot and write the comparison folder.

    Args:
        cfg: a resolved mecanum3 tracking config.
        out_dir: parent folder of the new run folder.
        frozen: optionally a finished run whose final Ŵa drive one more controller, the
            learned policy with frozen weights (same basis as the config's).
    """
    if cfg["plant"]["kind"] != "mecanum3" or cfg["task"]["kind"] != "tracking":
        raise ConfigError("plant.kind", "compare needs the mecanum3 tracking task")
    problem = build(cfg)
    if problem.trainer is not None:
        raise ConfigError("basis.train.lr", "compare keeps the hidden layers fixed; train with mwmr-torch train, "
                                            "then compare --frozen RUN_DIR")
    extra = []
    if frozen is not None:
        W = frozen_weights(frozen)
        L = problem.learner
        if len(W) != L.basis.size:
            raise ConfigError("basis", f"--frozen run has {len(W)} weights, the config's basis {L.basis.size}")
        basis = trained_basis(frozen, L.basis)
        extra.append(("learned (frozen weights)", FrozenPolicyController(L.task, basis, W, L.cost.R_inv),
                      f"Ŵa of {Path(frozen).name}"))
    T = cfg["duration"]
    t = np.round(np.arange(0.0, T + 1e-9, SAMPLE), 10)
    run_dir = new_run_dir(out_dir, cfg["name"] + "-compare")
    results = {}
    for name, c in (("learned (this paper)", cfg), ("actor–critic [29]", ac29_config(cfg))):
        r = run_learner(c, t)
        results[name] = {"e": r["e"], "tau": r["tau"], "tau_r": r["tau_r"], "tuning": "the config's gains", "nfev": r["nfev"]}
    for name, ctrl, desc in extra:
        r = run_controller(ctrl, problem, t, 1)
        results[name] = {"e": r["e"][:, 0], "tau": r["tau"][:, 0], "tau_r": r["tau_r"][:, 0], "nfev": r["nfev"],
                         "tuning": desc}
    for name, ctrl, gains in _baselines(problem.learner.task, cfg, GAIN_SCALES):
        r = run_controller(ctrl, problem, t, len(GAIN_SCALES))
        costs = [metrics(t, r["e"][:, b], r["tau"][:, b], r["tau_r"][:, b], cfg)["paper_cost"] for b in range(len(GAIN_SCALES))]
        costs = [c if math.isfinite(c) else math.inf for c in costs]
        b = int(np.argmin(costs))
        results[name] = {"e": r["e"][:, b], "tau": r["tau"][:, b], "tau_r": r["tau_r"][:, b], "nfev": r["nfev"],
                         "tuning": f"{gains}; s = {GAIN_SCALES[b]} of {list(GAIN_SCALES)} (min paper cost)"}
    table = {}
    for name, r in results.items():
        table[name] = {**metrics(t, r["e"], r["tau"], r["tau_r"], cfg), "tuning": r["tuning"]}
    write_json(run_dir / "comparison.json", {"config": cfg["name"], "slip": cfg["plant"]["slip"], "duration": T,
                                            "controllers": table})
    (run_dir / "comparison.md").write_text(_markdown(table, cfg))
    _figure(run_dir, t, results)
    _tensorboard(run_dir, t, results)
    return run_dir


def _markdown(table: dict, cfg: dict) -> str:
    lines = [f"# Comparison on {cfg['name']} (ρ = {cfg['plant']['slip']}, {cfg['duration']:g} s)", "",
             "| controller | ISE | IAE | band last third (x, y, θ) | peak |τ| first 1 s | ∫‖τ‖² | paper cost (14) |",
             "|---|---|---|---|---|---|---|"]
    for name, m in table.items():
        band = ", ".join(f"{v:.4f}" for v in m["band_last_third"])
        lines.append(f"| {name} | {m['ISE']:.4g} | {m['IAE']:.4g} | {band} | {m['peak_torque_first_second']:.3g} | "
                     f"{m['control_energy']:.4g} | {m['paper_cost']:.4g} |")
    lines += ["", "Gains:", ""] + [f"- {name}: {m['tuning']}" for name, m in table.items()]
    return "\n".join(lines) + "\n"


def _figure(run_dir: Path, t: np.ndarray, results: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(results)
    fig, axs = plt.subplots(n, 2, figsize=(12, 2.3 * n), sharex=True, constrained_layout=True, squeeze=False)
    taus = np.concatenate([r["tau"] for r in results.values()])
    errs = np.concatenate([r["e"][:, :3] for r in results.values()])
    tl = np.percentile(np.abs(taus), 99.5) * 1.1
    el = np.percentile(np.abs(errs), 99.5) * 1.1
    for i, (name, r) in enumerate(results.items()):
        for j in range(3):
            axs[i, 0].plot(t, r["tau"][:, j], lw=0.8, label=f"τ{j + 1}")
            axs[i, 1].plot(t, r["e"][:, j], lw=0.8, label=("e_x", "e_y", "e_θ")[j])
        axs[i, 0].set(ylabel="τ (N·m)", ylim=(-tl, tl), title=f"({chr(97 + 2 * i)}) control input — {name}")
        axs[i, 1].set(ylabel="error (m, rad)", ylim=(-el, el), title=f"({chr(98 + 2 * i)}) tracking error — {name}")
    for ax in axs[-1]:
        ax.set_xlabel("time (s)")
    axs[0, 0].legend(fontsize=7, loc="upper right")
    axs[0, 1].legend(fontsize=7, loc="upper right")
    fig.savefig(run_dir / "fig7.png", dpi=110)
    plt.close(fig)


def _tensorboard(run_dir: Path, t: np.ndarray, results: dict) -> None:
    for name, r in results.items():
        safe = "".join(ch if ch.isalnum() else "_" for ch in name).strip("_")
        logger = RunLogger(run_dir / safe)
        for k in range(0, len(t), 5):
            values = {f"control/tau{j + 1}": r["tau"][k, j] for j in range(3)}
            values.update({f"tracking/e{j + 1}": r["e"][k, j] for j in range(3)})
            logger.scalars(int(round(t[k] * 1000)), values)
        logger.close()
