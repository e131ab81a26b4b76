"""Figures of a finished run in the paper's panel layout (Figs. 3–6), as PNG and in TensorBoard.

``mwmr-torch report RUN_DIR`` writes into ``RUN_DIR/figures/``:

* ``tracking.png`` — (a)–(c) q_i and q_r,i against time, (d) the error q − q_r (Figs. 3/5);
  for regulation tasks the state against time;
* ``weights.png``  — (a) Ŵc and (b) Ŵa against time, the first ten highlighted (Figs. 4/6);
* ``learning.png`` — |δ| (Bellman error) and ‖Ŵc − Ŵa‖ on log scales.

The probing switch-off time is marked on every time axis.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import yaml

from ..core.config import parameter
from ..core.errors import RunFolderError  # noqa: F401 - its home, re-exported

AXES = [("x", "m"), ("y", "m"), ("θ", "rad")]


def load_run(run_dir: Path) -> tuple[dict, dict, dict]:
    """Config, summary and trajectory arrays of a run folder.

    Args:
        run_dir: the run folder.

    Raises:
        RunFolderError: when the folder or one of its files is missing or unreadable.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunFolderError(f"not a run folder: {run_dir}")
    try:
        cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
        summary = json.loads((run_dir / "summary.json").read_text())
        with np.load(run_dir / "trajectory.npz") as f:
            arrays = {k: f[k] for k in f.files}
    except FileNotFoundError as exc:
        raise RunFolderError(f"{run_dir} lacks {Path(exc.filename).name}: is it a finished run folder?") from None
    except (ValueError, OSError, yaml.YAMLError, json.JSONDecodeError) as exc:
        raise RunFolderError(f"{run_dir}: unreadable run file ({type(exc).__name__}: {exc})") from None
    needed = {"t", "x", "xr", "e", "tau", "Wc", "Wa", "delta"}
    if not needed <= set(arrays):
        raise RunFolderError(f"{run_dir}/trajectory.npz lacks {sorted(needed - set(arrays))}")
    return cfg, summary, arrays


def _mark_probing(ax, until: float, t_end: float) -> None:
    if until is not None and 0 < until < t_end:
        ax.axvline(until, color="0.4", ls="--", lw=0.9, label="probing off")


def tracking_figure(cfg: dict, arrays: dict):
    """Figs. 3/5: q_i with q_r,i, and the tracking error (member 0).

    Args:
        cfg: run config.
        arrays: trajectory arrays.
    """
    import matplotlib.pyplot as plt

    t, until = arrays["t"], parameter(cfg, "probing", "until", math.inf)
    x, xr, e = arrays["x"][:, 0], arrays["xr"][:, 0], arrays["e"][:, 0]
    if xr.shape[-1] == 0:  # regulation: the state against time
        fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
        for i in range(x.shape[-1]):
            ax.plot(t, x[:, i], label=f"x{i + 1}")
        _mark_probing(ax, until, t[-1])
        ax.set(xlabel="time (s)", ylabel="state", title="State (regulation)")
        ax.legend()
        return fig
    k = x.shape[-1] // 2
    names = AXES if k == 3 else [(f"q{i + 1}", "") for i in range(k)]
    fig, axs = plt.subplots(2, 2, figsize=(11, 7), constrained_layout=True)
    flat = axs.flatten()
    for i in range(min(k, 3)):
        ax = flat[i]
        name, unit = names[i]
        ax.plot(t, x[:, i], label=f"q{i + 1} ({name})")
        ax.plot(t, xr[:, i], "--", label=f"q_r,{i + 1}")
        _mark_probing(ax, until, t[-1])
        ax.set(xlabel="time (s)", ylabel=f"{name} ({unit})", title=f"({'abc'[i]}) tracking of q{i + 1}")
        ax.legend(loc="upper right", fontsize=8)
    ax = flat[3]
    for i in range(k):
        ax.plot(t, e[:, i], label=f"e{i + 1} = q{i + 1} − q_r,{i + 1}")
    _mark_probing(ax, until, t[-1])
    ax.set(xlabel="time (s)", ylabel="error (m, rad)", title="(d) tracking error q − q_r")
    ax.legend(loc="upper right", fontsize=8)
    inset = ax.inset_axes([0.45, 0.1, 0.5, 0.4])
    late = t >= t[-1] * 2 / 3
    for i in range(k):
        inset.plot(t[late], e[late, i], lw=0.8)
    inset.set_title("last third", fontsize=7)
    inset.tick_params(labelsize=6)
    return fig


def weights_figure(cfg: dict, arrays: dict):
    """Figs. 4/6: critic and actor weights against time, first ten highlighted.

    Args:
        cfg: run config.
        arrays: trajectory arrays.
    """
    import matplotlib.pyplot as plt

    t, until = arrays["t"], parameter(cfg, "probing", "until", math.inf)
    fig, axs = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True, sharex=True)
    for ax, key, title in ((axs[0], "Wc", "(a) critic weights Ŵc"), (axs[1], "Wa", "(b) actor weights Ŵa")):
        W = arrays[key][:, 0]
        if W.shape[1] > 10:
            ax.plot(t, W[:, 10:], color="0.8", lw=0.6)
        for i in range(min(10, W.shape[1])):
            ax.plot(t, W[:, i], lw=1.1, label=f"W{i + 1}")
        _mark_probing(ax, until, t[-1])
        ax.set(xlabel="time (s)", ylabel="weight", title=title)
    axs[1].legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8)
    return fig


def learning_figure(cfg: dict, arrays: dict):
    """Bellman error and ‖Ŵc − Ŵa‖ on log scales.

    Args:
        cfg: run config.
        arrays: trajectory arrays.
    """
    import matplotlib.pyplot as plt

    t, until = arrays["t"], parameter(cfg, "probing", "until", math.inf)
    fig, axs = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    tiny = np.finfo(float).tiny
    axs[0].semilogy(t, np.abs(arrays["delta"][:, 0]) + tiny)
    axs[0].set(xlabel="time (s)", ylabel="|δ|", title="Bellman error (28)")
    gap = np.linalg.norm(arrays["Wc"][:, 0] - arrays["Wa"][:, 0], axis=-1)
    axs[1].semilogy(t, gap + tiny)
    axs[1].set(xlabel="time (s)", ylabel="‖Ŵc − Ŵa‖", title="actor–critic weight gap")
    for ax in axs:
        _mark_probing(ax, until, t[-1])
        ax.grid(True, which="both", alpha=0.3)
    return fig


def report(run_dir: str | Path) -> list[Path]:
    """Draw a run's figures into ``run_dir/figures`` and attach them to its TensorBoard log.

    Args:
        run_dir: a finished (or diverged) run folder.

    Returns:
        The PNG files written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from torch.utils.tensorboard import SummaryWriter

    run_dir = Path(run_dir)
    cfg, summary, arrays = load_run(run_dir)
    out = run_dir / "figures"
    out.mkdir(exist_ok=True)
    written = []
    writer = SummaryWriter(log_dir=str(run_dir))
    try:
        for name, make in (("tracking", tracking_figure), ("weights", weights_figure), ("learning", learning_figure)):
            fig = make(cfg, arrays)
            fig.suptitle(f"{summary.get('name', run_dir.name)} — status {summary.get('status')}", fontsize=10)
            path = out / f"{name}.png"
            fig.savefig(path, dpi=120)
            writer.add_figure(f"figures/{name}", fig, global_step=int(round(float(arrays["t"][-1]) * 1000)))
            plt.close(fig)
            written.append(path)
    finally:
        writer.close()
    return written


def summary_row(run_dir: Path) -> dict:
    """One table row of a run's summary: slip, status, per-axis band, ‖Ŵc − Ŵa‖/‖Ŵc‖, drift.

    Args:
        run_dir: a run folder.
    """
    cfg, s, _ = load_run(run_dir)
    band = s.get("error_band") or {}

    def fmt(v):
        return "–" if v is None else f"{v:.3g}"
    return {
        "run": Path(run_dir).name, "ρ": parameter(cfg, "plant", "slip", 0.0), "status": s["status"],
        "e band min (x, y, θ)": ", ".join(f"{v:.4f}" for v in band.get("min", [])) or "–",
        "e band max (x, y, θ)": ", ".join(f"{v:.4f}" for v in band.get("max", [])) or "–",
        "max abs": fmt(band.get("abs_max")),
        "‖Ŵc−Ŵa‖/‖Ŵc‖": fmt(s.get("weight_gap_relative")),
        "Ŵc drift (last third)": fmt((s.get("weight_drift") or {}).get("critic")),
        "wall s": f"{s['wall_seconds']:.0f}",
    }


def table(run_dirs) -> list[dict]:
    """One :func:`summary_row` per run folder, for ``mwmr-torch table``: each given folder, or
    each run folder inside a given folder that is not one itself (a sweep's, a ``runs/``).

    Args:
        run_dirs: run folders or folders holding them.

    Raises:
        RunFolderError: no run folder was found.
    """
    runs = []
    for p in map(Path, run_dirs):
        holds_runs = p.is_dir() and not (p / "summary.json").exists()
        runs += sorted(q for q in p.iterdir() if (q / "summary.json").exists()) if holds_runs else [p]
    if not runs:
        raise RunFolderError("no run folders found")
    return [summary_row(run) for run in runs]


def diagnose(run_dir, window: float) -> dict:
    """What ``mwmr-torch diagnose`` prints: the persistence of excitation of a finished run,
    eigenvalues of ∫σ̄σ̄ᵀdt over windows of ``window`` seconds
    (:func:`~mwmr_torch.analysis.diagnostics.excitation`), and where the actor is (34)'s modified
    law with ηa > 0 Theorem 1's gain conditions
    (:func:`~mwmr_torch.analysis.diagnostics.theorem1_gains`).

    Args:
        run_dir: the run folder.
        window: window length (s), positive.

    Returns:
        ``{"N": terms, "theorem1": the gain check or None, "excitation": one row per window}``.

    Raises:
        RunFolderError: the folder has no ``sigma_bar`` (an older version's) or ``window`` is not positive.
    """
    from ..analysis.diagnostics import excitation, theorem1_gains
    from ..core.values import matrix

    cfg, summary, arrays = load_run(run_dir)
    if "sigma_bar" not in arrays:
        raise RunFolderError(f"{run_dir}/trajectory.npz has no sigma_bar (written by an older version)")
    if not window > 0:
        raise RunFolderError("--window must be positive")
    c, a = cfg["critic"], cfg["actor"]
    N = arrays["Wc"].shape[-1]
    theorem = None
    if a["law"] == "modified" and a["eta_a"] > 0:
        g0 = float(np.linalg.eigvalsh(matrix(c["Gamma0"], N, "critic.Gamma0").numpy()).max())
        theorem = dict(theorem1_gains(a["eta_a1"], a["eta_a2"], a["eta_a"], c["beta"], g0), gamma0_max=g0)
    return {"N": N, "theorem1": theorem, "excitation": excitation(arrays["t"], arrays["sigma_bar"][:, 0], window)}
