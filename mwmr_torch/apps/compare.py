"""``mwmr-torch compare CONFIG.yaml``: the paper's Fig. 7 — the learned controller against
the actor–critic of [29], robust NN PD [36], backstepping, PD and LQR, on the same robot,
slip, reference, initial state and duration.

The baselines are ``compare.controllers`` (built-in names or ``module:Name``, see
:func:`baselines`). Fairness: every controller that takes a ``scale`` gets its gains scaled
by each of ``compare.scales`` (one batched simulation) and keeps the scale with the smallest
paper cost (14) over the run — each baseline is tuned for the criterion the paper optimises.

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

from ..analysis.metrics import metrics
from ..controllers import FrozenPolicyController, TrackingController
from ..core.config import ConfigError, parameter
from ..core.registry import create
from ..engine.components import CONTROLLERS
from ..engine.problem import build, matrix
from ..engine.rollout import run_controller, run_learner  # noqa: F401 - the rollouts compare runs
from ..io.checkpoint import CheckpointError, UnsafeCheckpoint
from ..io.checkpoint import read as read_checkpoint
from ..io.rundir import new_run_dir, write_json
from ..io.tblog import RunLogger

SAMPLE = 0.02  # s between samples for the metrics


def ac29_config(cfg: dict) -> dict:
    """The actor–critic of Kamalapurkar et al. [29] on the same learner: no discount, no
    λ_M, and the actor law Ŵ̇a = −ηa1(Ŵa − Ŵc) − ηa2Ŵa (ηa = 0 in (34)).

    Args:
        cfg: the resolved config.
    """
    c = copy.deepcopy(cfg)
    c["cost"]["discount"] = 0.0
    c["cost"]["lambda_m"] = {"kind": "none", "params": {}}
    c["actor"]["eta_a"] = 0.0
    c["actor"]["law"] = "modified"
    return c


def baselines(cfg: dict, task) -> list[tuple]:
    """The controllers of ``compare.controllers``, each built for every gain multiplier of
    ``compare.scales`` when it takes a ``scale`` (once otherwise), through the controller
    registry (:data:`mwmr_torch.engine.components.CONTROLLERS`): built-ins and ``module:Name`` alike.

    Args:
        cfg: the resolved config.
        task: the tracking task.

    Returns:
        ``[(label, controller, gain sets, description)]``.

    Raises:
        ConfigError: an unknown controller, or one that is not a TrackingController.
    """
    Q = matrix(cfg["cost"]["Q"], task.error_dim, "cost.Q").numpy()
    R = matrix(cfg["cost"]["R"], task.plant.input_dim, "cost.R").numpy()
    out = []
    for i, entry in enumerate(cfg["compare"]["controllers"]):
        entry = entry if isinstance(entry, dict) else {"kind": entry}
        key = f"compare.controllers[{i}]"
        comp = CONTROLLERS.resolve(entry["kind"], key, cfg["plugin_path"])
        names, _ = comp.signature()
        scales = list(cfg["compare"]["scales"]) if "scale" in names else [1.0]
        scale = torch.tensor(scales, dtype=torch.float64)
        ctrl = create(comp, f"{key}.kind", dict(entry.get("params") or {}), {},
                      {"task": task, "scale": scale, "Q": Q, "R": R, "seed": cfg["seed"]})
        if not isinstance(ctrl, TrackingController):
            raise ConfigError(key, f"{entry['kind']} must build a mwmr_torch.controllers.TrackingController, "
                                   f"got {type(ctrl).__name__}")
        label = entry.get("label") or getattr(comp.factory, "label", None) or getattr(ctrl, "name", None) or entry["kind"]
        desc = ((comp.factory.__doc__ or "").strip().splitlines() or [entry["kind"]])[0]
        out.append((label, ctrl, scales, desc))
    return out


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
    controllers = baselines(cfg, problem.learner.task)  # a bad controller fails here, before any folder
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
    for name, ctrl, scales, gains in controllers:
        r = run_controller(ctrl, problem, t, len(scales))
        costs = [metrics(t, r["e"][:, b], r["tau"][:, b], r["tau_r"][:, b], cfg)["paper_cost"] for b in range(len(scales))]
        costs = [c if math.isfinite(c) and not st.diverged else math.inf for c, st in zip(costs, r["status"])]
        b = int(np.argmin(costs))
        tuning = f"{gains}; s = {scales[b]} of {scales} (min paper cost)" if len(scales) > 1 else gains
        results[name] = {"e": r["e"][:, b], "tau": r["tau"][:, b], "tau_r": r["tau_r"][:, b], "nfev": r["nfev"],
                         "tuning": tuning}
    table = {}
    for name, r in results.items():
        table[name] = {**metrics(t, r["e"], r["tau"], r["tau_r"], cfg), "tuning": r["tuning"]}
    write_json(run_dir / "comparison.json", {"config": cfg["name"], "slip": parameter(cfg, "plant", "slip", 0.0), "duration": T,
                                            "controllers": table})
    (run_dir / "comparison.md").write_text(_markdown(table, cfg))
    _figure(run_dir, t, results)
    _tensorboard(run_dir, t, results, table, cfg)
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


def _tensorboard(run_dir: Path, t: np.ndarray, results: dict, table: dict, cfg: dict) -> None:
    """One sub-run per controller, each with the custom-scalars layout of a run, its metrics
    as text and as one row of the HPARAMS tab (`tensorboard --logdir COMPARE_DIR`)."""
    for name, r in results.items():
        safe = "".join(ch if ch.isalnum() else "_" for ch in name).strip("_")
        logger = RunLogger(run_dir / safe)
        logger.layout(6, tracking=True)
        for k in range(0, len(t), 5):
            values = {f"control/tau{j + 1}": r["tau"][k, j] for j in range(3)}
            values.update({f"tracking/e{j + 1}": r["e"][k, j] for j in range(6)})
            logger.scalars(int(round(t[k] * 1000)), values)
        m = table[name]
        logger.text("metrics", json.dumps(m, indent=2))
        logger.hparams({"controller": name, "tuning": m["tuning"], "config": cfg["name"]},
                       {"final/ISE": m["ISE"], "final/IAE": m["IAE"], "final/band_abs_max": m["band_abs_max"],
                        "final/paper_cost": m["paper_cost"]})
        logger.close()
