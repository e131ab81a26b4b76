"""TensorBoard logging of a run into the run folder's own event file.

Tags use uniform namespaces: ``critic/…``, ``actor/…``, ``tracking/…``, ``control/…``,
``cost/…`` and ``solver/…``.
"""
from __future__ import annotations

import contextlib
import threading
import time
from pathlib import Path

import numpy as np
from tensorboard.compat.proto.summary_pb2 import Summary
from torch.utils.tensorboard import SummaryWriter
from torch.utils.tensorboard.summary import custom_scalars
from torch.utils.tensorboard.summary import hparams as hparams_summary

from ..core.atomic import WriteError


def flatten(cfg: dict, prefix: str = "") -> dict:
    """Nested config → ``{"a.b": value}`` with values TensorBoard accepts as hparams.

    Args:
        cfg: nested dict.
        prefix: key prefix.
    """
    out = {}
    for k, v in cfg.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        elif isinstance(v, bool) or v is None or isinstance(v, (list, tuple)):
            out[key] = str(v)
        elif isinstance(v, (int, float, str)):
            out[key] = v
        else:
            out[key] = str(v)
    return out


def _quiet_writer_thread(args, _default=threading.excepthook):
    """TensorBoard's writer thread dies on a full disk with a traceback of its own; the run
    reports the same error as one line (:class:`~mwmr_torch.core.atomic.WriteError`) at its next
    write, so that thread's OSError is not printed twice."""
    if issubclass(args.exc_type, OSError) and type(args.thread).__name__ == "_AsyncWriterThread":
        return
    _default(args)


threading.excepthook = _quiet_writer_thread


@contextlib.contextmanager
def _writing(run_dir: Path):
    try:
        yield
    except OSError as exc:
        raise WriteError(Path(run_dir) / "events.out.tfevents.*", exc) from None


class RunLogger:
    """Scalars and hyper-parameters of one run, all in ``run_dir``'s single event file.

    Args:
        run_dir: the run folder.
        purge_step: on resume, TensorBoard drops earlier events at steps ≥ this one (the
            stretch logged after the checkpoint), so curves have no duplicated stretch.
    """

    def __init__(self, run_dir: Path, purge_step: int | None = None):
        self.run_dir = Path(run_dir)
        with _writing(self.run_dir):
            self.writer = SummaryWriter(log_dir=str(run_dir), purge_step=purge_step)

    def hparams(self, cfg: dict, metrics: dict) -> None:
        """Write the config as hyper-parameters with the given final metrics.

        ``SummaryWriter.add_hparams`` would open a second event file in a sub-folder;
        writing the three hparams summaries directly keeps one file per run.

        Args:
            cfg: the resolved config.
            metrics: ``{tag: value}`` of final metrics (tags also logged as scalars).
        """
        exp, ssi, sei = hparams_summary(flatten(cfg), metrics)
        with _writing(self.run_dir):
            fw = self.writer._get_file_writer()
            for s in (exp, ssi, sei):
                fw.add_summary(s)
            for tag, value in metrics.items():
                self.writer.add_scalar(tag, value, 0)

    def scalars(self, step: int, values: dict, walltime: float | None = None) -> None:
        """Log ``{tag: float}`` at one step, as one event (one write for all the tags:
        ``add_scalar`` per tag made TensorBoard writing the larger cost of a run).

        Args:
            step: global step (the logging index; simulated time is ``step·every``).
            values: tag → value.
            walltime: optional wall time stamp.
        """
        summary = Summary(value=[Summary.Value(tag=tag, simple_value=float(v)) for tag, v in values.items()])
        with _writing(self.run_dir):
            self.writer._get_file_writer().add_summary(summary, step, time.time() if walltime is None else walltime)

    def layout(self, error_dim: int, tracking: bool) -> None:
        """Write the custom-scalars layout (TensorBoard's CUSTOM SCALARS tab): one multi-line
        chart per quantity instead of one chart per tag — every critic weight together, every
        actor weight, the errors, each q_i against its reference, the torques, the Bellman
        error beside the extrapolation points' RMS.

        Args:
            error_dim: entries of the error e (the plant state size).
            tracking: whether the task tracks a reference (position and velocity halves).
        """
        k = error_dim // 2 if tracking else error_dim
        axes = [f"q{i + 1}" for i in range(k)]
        tracking_charts = {
            ("position errors e_q" if tracking else "state x"): ["Multiline", [rf"^tracking/e{i + 1}$" for i in range(k)]],
        }
        if tracking:
            tracking_charts["velocity errors e_v"] = ["Multiline", [rf"^tracking/e{i + 1}$" for i in range(k, error_dim)]]
            for q in axes:
                tracking_charts[f"{q} and its reference"] = ["Multiline", [rf"^tracking/{q}$", rf"^tracking/{q}_ref$"]]
        charts = {
            "critic": {"Ŵc: every weight": ["Multiline", [r"^critic/W\d+$"]],
                       "Bellman error δ, and its RMS at the extrapolation points":
                           ["Multiline", [r"^critic/bellman_error$", r"^critic/bellman_error_points_rms$"]],
                       "‖Ŵc‖": ["Multiline", [r"^critic/weight_norm$"]]},
            "actor": {"Ŵa: every weight": ["Multiline", [r"^actor/W\d+$"]],
                      "‖Ŵc − Ŵa‖": ["Multiline", [r"^actor/weight_gap$"]]},
            "tracking": tracking_charts,
            "control": {"plant input τ": ["Multiline", [r"^control/tau\d+$"]],
                        "learner input u (with probing)": ["Multiline", [r"^control/u\d+$"]]},
            "cost": {"∫U dt": ["Multiline", [r"^cost/accumulated$"]]},
        }
        with _writing(self.run_dir):
            self.writer._get_file_writer().add_summary(custom_scalars(charts))

    def text(self, tag: str, body: str, step: int = 0) -> None:
        """A text summary (TensorBoard's TEXT tab), shown as preformatted text.

        Args:
            tag: e.g. ``config`` or ``summary``.
            body: the text (YAML, JSON, …).
            step: global step.
        """
        with _writing(self.run_dir):
            self.writer.add_text(tag, "\n".join("    " + line for line in body.splitlines()), step)

    def histograms(self, step: int, values: dict) -> None:
        """Histograms of vectors at one step (TensorBoard's HISTOGRAMS and DISTRIBUTIONS tabs).

        Args:
            step: global step.
            values: ``{tag: array}``.
        """
        with _writing(self.run_dir):
            for tag, v in values.items():
                self.writer.add_histogram(tag, np.asarray(v, dtype=np.float64), step)

    @staticmethod
    def vector_tags(prefix: str, values: np.ndarray) -> dict:
        """``{prefix00: v0, prefix01: v1, …}`` for one vector.

        Args:
            prefix: tag prefix, e.g. ``critic/W``.
            values: ``(N,)`` array.
        """
        width = max(2, len(str(len(values) - 1)))
        return {f"{prefix}{i:0{width}d}": v for i, v in enumerate(values)}

    def close(self) -> None:
        """Flush and close the event file (no arguments)."""
        with _writing(self.run_dir):
            self.writer.flush()
            self.writer.close()


def _tb_values(sample: dict, member: int, tracking: bool) -> dict:
    b = member
    values = {
        "critic/bellman_error": sample["delta"][b],
        "actor/weight_gap": np.linalg.norm(sample["Wc"][b] - sample["Wa"][b]),
        "critic/weight_norm": np.linalg.norm(sample["Wc"][b]),
        "cost/accumulated": sample["J"][b],
    }
    if "delta_points_rms" in sample:
        values["critic/bellman_error_points_rms"] = sample["delta_points_rms"][b]
    for i, e in enumerate(sample["e"][b]):
        values[f"tracking/e{i + 1}"] = e
    if tracking:
        k = sample["x"].shape[-1] // 2
        for i in range(k):
            values[f"tracking/q{i + 1}"] = sample["x"][b, i]
            values[f"tracking/q{i + 1}_ref"] = sample["xr"][b, i]
    for i, v in enumerate(sample["tau"][b]):
        values[f"control/tau{i + 1}"] = v
    for i, v in enumerate(sample["u"][b]):
        values[f"control/u{i + 1}"] = v
    return values

def log_sample(logger: RunLogger, t: float, sample: dict, tracking: bool, histograms: bool = False) -> None:
    """Log one recorded sample (member 0) at step = simulated time in ms.

    Args:
        logger: the run's logger.
        t: simulated time (s).
        sample: a :class:`~mwmr_torch.io.recorder.Recorder` sample.
        tracking: whether the task tracks a reference.
        histograms: also the histograms of Ŵc and Ŵa (``critic/weights``, ``actor/weights``).
    """
    step = int(round(float(t) * 1000))
    values = _tb_values(sample, 0, tracking)
    values.update(logger.vector_tags("critic/W", sample["Wc"][0]))
    values.update(logger.vector_tags("actor/W", sample["Wa"][0]))
    logger.scalars(step, values)
    if histograms:
        logger.histograms(step, {"critic/weights": sample["Wc"][0], "actor/weights": sample["Wa"][0]})


#: about this many weight histograms per run (one per sample would dominate the event file)
HISTOGRAMS = 100


def histogram_every(samples: int) -> int:
    """Log the weight histograms at every this many samples.

    Args:
        samples: the run's number of logging times.
    """
    return max(1, samples // HISTOGRAMS)


def open_run(logger: RunLogger, cfg: dict, error_dim: int, tracking: bool) -> None:
    """What every run's event file starts with: the custom-scalars layout and the resolved
    config as text.

    Args:
        logger: the run's logger.
        cfg: the resolved config.
        error_dim: entries of the error e.
        tracking: whether the task tracks a reference.
    """
    import yaml

    logger.layout(error_dim, tracking)
    logger.text("config", yaml.safe_dump(cfg, sort_keys=False, default_flow_style=None))


def close_run(logger: RunLogger, summary: dict, step: int) -> None:
    """The final summary as text (TensorBoard's TEXT tab).

    Args:
        logger: the run's logger.
        summary: the run's summary.json contents.
        step: global step of the end.
    """
    import json

    shown = {k: v for k, v in summary.items() if k not in ("critic_weights", "actor_weights", "x_final",
                                                             "basis_exponents", "basis_coefficients")}
    logger.text("summary", json.dumps(shown, indent=2, default=str), step)


def final_metrics(summary: dict) -> dict:
    """The ``final/…`` metrics beside the hyper-parameters (TensorBoard's HPARAMS tab).

    Args:
        summary: a run's summary.json contents.
    """
    metrics = {"final/weight_gap": summary["weight_gap"], "final/cost": summary["cost"],
               "final/completed": float(summary["status"] == "completed")}
    if summary.get("error_band"):
        metrics["final/error_band_abs_max"] = summary["error_band"]["abs_max"]
    return metrics
