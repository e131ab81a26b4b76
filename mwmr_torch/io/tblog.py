"""TensorBoard logging of a run into the run folder's own event file.

Tags use uniform namespaces: ``critic/…``, ``actor/…``, ``tracking/…`` (a tracking run's error
and positions) or ``state/…`` (a regulation run's state), ``control/…``, ``cost/…``, ``basis/…``
(a trained basis' loss), ``evaluate/…`` and, for a bench, ``bench/…``.
TensorBoard's step is simulated time in milliseconds.
"""
from __future__ import annotations

import contextlib
import functools
from pathlib import Path

import numpy as np
from tensorboard.compat.proto.summary_pb2 import HistogramProto, Summary
from torch.utils.tensorboard.summary import custom_scalars, text
from torch.utils.tensorboard.summary import hparams as hparams_summary

from ..core.atomic import WriteError
from ..core.config import dump
from ..engine.session import Sink
from .events import EventFile, ScalarEncoder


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
            self.file = EventFile(self.run_dir, purge_step=purge_step)
        self._encoders: dict[tuple, ScalarEncoder] = {}

    def _write(self, summary: Summary | bytes, step: int = 0, walltime: float | None = None) -> None:
        data = summary if isinstance(summary, bytes) else summary.SerializeToString()
        with _writing(self.run_dir):
            self.file.summary(data, step, walltime)

    def hparams(self, cfg: dict, metrics: dict, later: tuple = ()) -> None:
        """Write the config as hyper-parameters with the given final metrics.

        ``SummaryWriter.add_hparams`` would open a second event file in a sub-folder;
        writing the three hparams summaries directly keeps one file per run.

        Args:
            cfg: the resolved config (or the part of it to show).
            metrics: ``{tag: value}`` of final metrics (tags also logged as scalars).
            later: metric tags a later command logs as scalars (``evaluate/…``): HParams shows
                them once they are there.
        """
        for s in hparams_summary(flatten(cfg), {**metrics, **{tag: 0.0 for tag in later if tag not in metrics}}):
            self._write(s)
        self.scalars(0, metrics)

    def scalars(self, step: int, values: dict, walltime: float | None = None) -> None:
        """Log ``{tag: float}`` at one step, as one event (one write for all the tags:
        ``add_scalar`` per tag made TensorBoard writing the larger cost of a run).

        Args:
            step: global step (simulated time in milliseconds).
            values: tag → value.
            walltime: optional wall time stamp.
        """
        self._write(Summary(value=[Summary.Value(tag=tag, simple_value=float(v)) for tag, v in values.items()]),
                    step, walltime)

    def scalar_vector(self, step: int, tags: tuple, values, walltime: float | None = None) -> None:
        """Log one value per tag at one step: :meth:`scalars` for a fixed tag list, encoded from
        a byte template made once per list (a sample's ~130 scalars in microseconds).

        Args:
            step: global step.
            tags: the tags (the same tuple at every call of a run).
            values: one number per tag.
            walltime: optional wall time stamp.
        """
        self._write(self._encoder(tags)(values), step, walltime)

    def scalar_rows(self, steps, tags: tuple, values) -> None:
        """:meth:`scalar_vector` for many steps at once (one event each, encoded together).

        Args:
            steps: the global steps ``(n,)``.
            tags: the tags (the same tuple at every call of a run).
            values: one row of numbers per step ``(n, len(tags))``.
        """
        with _writing(self.run_dir):
            self.file.summaries(self._encoder(tags).rows(values), steps)

    def _encoder(self, tags: tuple) -> ScalarEncoder:
        encode = self._encoders.get(tags)
        if encode is None:
            encode = self._encoders[tags] = ScalarEncoder(tags)
        return encode

    def layout(self, error_dim: int, tracking: bool, optimal: bool = False) -> None:
        """Write the custom-scalars layout (TensorBoard's CUSTOM SCALARS tab): one multi-line
        chart per quantity instead of one chart per tag — every critic weight together, every
        actor weight, the errors, each q_i against its reference, the torques, the Bellman
        error beside the extrapolation points' RMS.

        Args:
            error_dim: entries of the error e (the plant state size).
            tracking: whether the task tracks a reference (position and velocity halves).
            optimal: whether the problem has a known optimum (V̂ − V* and û − u* charts).
        """
        k = error_dim // 2 if tracking else error_dim
        axes = [f"q{i + 1}" for i in range(k)]
        tracking_charts = {"position errors e_q": ["Multiline", [rf"^tracking/e{i + 1}$" for i in range(k)]]} if tracking \
            else {"state x": ["Multiline", [rf"^state/x{i + 1}$" for i in range(k)]]}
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
            ("tracking" if tracking else "state"): tracking_charts,
            "control": ({"plant input τ": ["Multiline", [r"^control/tau\d+$"]]} if tracking else {})
            | {"learner input u (with probing)" if tracking else "input u (with probing)": ["Multiline", [r"^control/u\d+$"]]},
            "cost": {"∫U dt": ["Multiline", [r"^cost/accumulated$"]]},
        }
        if optimal:
            charts["critic"]["V̂(x(t)) − V*(x(t))"] = ["Multiline", [r"^critic/value_error$"]]
            charts["critic"]["rms(V̂ − V*) / rms V* over the region"] = ["Multiline", [r"^critic/value_error_region$"]]
            charts["actor"]["û − u*(x(t))"] = ["Multiline", [r"^actor/control_error\d+$"]]
        self._write(custom_scalars(charts))

    def text(self, tag: str, body: str, step: int = 0) -> None:
        """A text summary (TensorBoard's TEXT tab), shown as preformatted text.

        Args:
            tag: e.g. ``config`` or ``summary``.
            body: the text (YAML, JSON, …).
            step: global step.
        """
        self._write(text(tag, "\n".join("    " + line for line in body.splitlines())), step)

    def histograms(self, step: int, values: dict) -> None:
        """Histograms of vectors at one step (TensorBoard's HISTOGRAMS and DISTRIBUTIONS tabs).

        Args:
            step: global step.
            values: ``{tag: array}``.
        """
        for tag, v in values.items():
            self._write(Summary(value=[Summary.Value(tag=tag, histo=histogram_proto(v, HISTOGRAM_BINS))]), step)

    def flush(self) -> None:
        """Push what is buffered to the event file, so TensorBoard sees it now (no arguments)."""
        with _writing(self.run_dir):
            self.file.flush()

    def close(self) -> None:
        """Flush and close the event file (no arguments)."""
        with _writing(self.run_dir):
            self.file.close()


@functools.lru_cache(maxsize=64)
def sample_tags(n_e: int, n_q: int, n_tau: int, n_u: int, n_w: int, points: bool, optimal: bool = False,
                tracking: bool = True) -> tuple:
    """The scalar tags of a sample, in the order of :func:`sample_scalars`' values: a tracking
    run's error as ``tracking/e…`` and its plant input as ``control/tau…``; a regulation run's
    state as ``state/x…`` and its one input (τ = u) as ``control/u…`` alone.

    Args:
        n_e: entries of the error e.
        n_q: tracked positions (0 without a reference).
        n_tau: plant inputs.
        n_u: learner inputs.
        n_w: basis size N (weights of the critic and of the actor).
        points: whether the run has extrapolation points (their RMS Bellman error).
        optimal: whether the problem has a known optimum (V̂ − V* and û − u* along the run).
        tracking: whether the task tracks a reference.
    """
    tags = ["critic/bellman_error", "actor/weight_gap", "critic/weight_norm", "cost/accumulated"]
    tags += ["critic/bellman_error_points_rms"] * points
    tags += (["critic/value_error"] + [f"actor/control_error{i + 1}" for i in range(n_u)]) * optimal
    tags += [f"tracking/e{i + 1}" if tracking else f"state/x{i + 1}" for i in range(n_e)]
    tags += [tag for i in range(n_q) for tag in (f"tracking/q{i + 1}", f"tracking/q{i + 1}_ref")]
    tags += [f"control/tau{i + 1}" for i in range(n_tau * tracking)] + [f"control/u{i + 1}" for i in range(n_u)]
    width = max(2, len(str(n_w - 1)))
    tags += [f"critic/W{i:0{width}d}" for i in range(n_w)] + [f"actor/W{i:0{width}d}" for i in range(n_w)]
    return tuple(tags)


def sample_scalars(sample: dict, member: int, tracking: bool) -> tuple[tuple, np.ndarray]:
    """A member's scalars of one sample: the tags (:func:`sample_tags`) and their values.

    Args:
        sample: a :class:`~mwmr_torch.io.recorder.Recorder` sample.
        member: the batch member.
        tracking: whether the task tracks a reference (then q_i and its reference are logged).
    """
    tags, values = sample_matrix(_one(sample), member, tracking)
    return tags, values[0]


def _one(sample: dict, t: float | None = None) -> dict:
    """One recorded sample as a block of one (:func:`sample_matrix`), at time ``t`` where given."""
    block = {k: np.asarray(v)[None] for k, v in sample.items() if k != "t"}
    if t is not None:
        block["t"] = np.asarray([float(t)])
    return block


def sample_matrix(block: dict, member: int, tracking: bool) -> tuple[tuple, np.ndarray]:
    """A member's scalars of many samples at once: the tags (:func:`sample_tags`) and one row
    of values per sample, in the order of :func:`sample_scalars`' (array operations over all the
    samples: one sample at a time cost ~50 µs of NumPy calls, a tenth of the main job).

    Args:
        block: the samples' arrays stacked, ``{key: (n, B, ...)}`` (``t`` not read).
        member: the batch member.
        tracking: whether the task tracks a reference (then q_i and its reference are logged).
    """
    b = member
    Wc, Wa, e = block["Wc"][:, b], block["Wa"][:, b], block["e"][:, b]
    n = Wc.shape[0]
    points, optimal = "delta_points_rms" in block, "value_error" in block
    k = block["x"].shape[-1] // 2 if tracking else 0
    head = [block["delta"][:, b], np.linalg.norm(Wc - Wa, axis=-1), np.linalg.norm(Wc, axis=-1), block["J"][:, b]]
    if points:
        head.append(block["delta_points_rms"][:, b])
    head = [np.asarray(h, dtype=np.float64).reshape(n, 1) for h in head]
    if optimal:
        head += [block["value_error"][:, b].reshape(n, 1), block["control_error"][:, b].reshape(n, -1)]
    q = np.stack((block["x"][:, b, :k], block["xr"][:, b, :k]), -1).reshape(n, -1)  # q1, q1_ref, q2, …
    tau, u = block["tau"][:, b].reshape(n, -1), block["u"][:, b].reshape(n, -1)
    values = np.concatenate((*head, e, q, tau if tracking else tau[:, :0], u, Wc, Wa), -1)
    return sample_tags(e.shape[1], k, tau.shape[1], u.shape[1], Wc.shape[1], points, optimal, tracking), values


def histogram_proto(values, bins: int) -> HistogramProto:
    """The histogram of ``values`` exactly as ``torch.utils.tensorboard.summary.histogram``
    makes it (NumPy's ``histogram`` with ``bins`` equal bins, trimmed to the occupied buckets
    with one empty bucket on the left), written out for a short vector: NumPy's general
    histogram spent ~0.12 ms of Python per call, most of a sweep's logging (6,400 per 64 runs).

    Args:
        values: the vector (any shape; finite).
        bins: the number of equal bins.
    """
    a = np.asarray(values, dtype=np.float64).reshape(-1)
    if a.size == 0:
        raise ValueError("The input has no element.")
    lo, hi = a.min(), a.max()
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise ValueError(f"autodetected range of [{lo}, {hi}] is not finite")
    first, last = (lo - 0.5, hi + 0.5) if lo == hi else (lo, hi)
    edges = np.linspace(first, last, bins + 1)
    # NumPy's uniform-bin indices, with its corrections within an ulp of the edges
    idx = ((a - first) / (last - first) * bins).astype(np.intp)
    idx[idx == bins] -= 1
    idx[a < edges[idx]] -= 1
    idx[(a >= edges[idx + 1]) & (idx != bins - 1)] += 1
    counts = np.bincount(idx, minlength=bins)
    occupied = np.flatnonzero(counts)
    start, end = int(occupied[0]), int(occupied[-1]) + 1
    counts = counts[start - 1:end] if start > 0 else np.concatenate(([0], counts[:end]))
    return HistogramProto(min=lo, max=hi, num=a.size, sum=a.sum(),
                          sum_squares=a.dot(a), bucket_limit=edges[start:end + 1].tolist(), bucket=counts.tolist())


def log_sample(logger: RunLogger, t: float, sample: dict, tracking: bool, histograms: bool = False,
               region_error=None) -> None:
    """Log one recorded sample (member 0) at step = simulated time in ms.

    Args:
        logger: the run's logger.
        t: simulated time (s).
        sample: a :class:`~mwmr_torch.io.recorder.Recorder` sample.
        tracking: whether the task tracks a reference.
        histograms: also the histograms of Ŵc and Ŵa (``critic/weights``, ``actor/weights``) and,
            with ``region_error``, ``critic/value_error_region``.
        region_error: ``Wc → rms(V̂ − V*)/rms V*`` over the problem's region
            (:func:`~mwmr_torch.optimal.known.region_value_error`), or None.
    """
    log_samples(logger, _one(sample, t), 0, tracking, [0] if histograms else (), region_error)


def log_samples(logger: RunLogger, block: dict, member: int, tracking: bool, histograms=(),
                region_error=None) -> None:
    """Log many recorded samples of one member (:func:`log_sample`'s events, the scalars of all
    of them encoded at once).

    Args:
        logger: the member's logger.
        block: the samples stacked (:func:`~mwmr_torch.io.recorder.stack_rows`: ``{key: (n, B, ...)}``,
            ``t`` ``(n,)``).
        member: the batch member.
        tracking: whether the task tracks a reference.
        histograms: the indices into the block of the samples that also log the weight
            histograms (and, with ``region_error``, ``critic/value_error_region``).
        region_error: as :func:`log_sample`'s, or None.
    """
    steps = np.rint(np.asarray(block["t"], dtype=np.float64) * 1000).astype(np.int64)
    logger.scalar_rows(steps, *sample_matrix(block, member, tracking))
    for j in histograms:
        step = int(steps[j])
        Wc = block["Wc"][j, member]
        logger.histograms(step, {"critic/weights": Wc, "actor/weights": block["Wa"][j, member]})
        if region_error is not None:  # at the histograms' modest rate: a basis evaluation on the whole region
            logger.scalars(step, {"critic/value_error_region": region_error(Wc)})


class BoardSink(Sink):
    """A run session's TensorBoard log (:class:`~mwmr_torch.engine.session.Sink`): every
    recorded sample of member 0 (:func:`log_sample`, histograms every ``every`` samples), the
    run's other scalars, the event file flushed before each checkpoint (a ``kill -9`` after a
    checkpoint loses no event from before it).

    Args:
        logger: the run's :class:`RunLogger`.
        tracking: whether the task tracks a reference.
        every: the histograms' spacing in samples (:func:`histogram_every`).
        region_error: as :func:`log_sample`'s, or None.
    """

    def __init__(self, logger: RunLogger, tracking: bool, every: int, region_error=None):
        self.logger, self.tracking, self.every, self.region_error = logger, tracking, every, region_error

    def samples(self, session, samples: list[dict]) -> None:
        """Log them.

        Args:
            session: the run session.
            samples: the recorder's samples, the last ones it holds.
        """
        first = len(session.recorder) - len(samples)
        due = [j for j in range(len(samples)) if histogram_due(first + j, self.every)]
        log_samples(self.logger, session.recorder.stacked(first), 0, self.tracking, due, self.region_error)

    def scalars(self, session, t: float, values: dict) -> None:
        """Log them at ``t``.

        Args:
            session: the run session.
            t: simulated time (s).
            values: ``{tag: value}``.
        """
        self.logger.scalars(int(round(t * 1000)), values)

    def after(self, session, i: int, outcome, due: bool) -> None:
        """Flush the event file where the session says a write is due (at a checkpoint, whose
        events must be on disk before it, and at least every second: a run watched in
        TensorBoard shows its samples while it runs).

        Args:
            session: the run session.
            i: the sample's index.
            outcome: the run so far.
            due: a checkpoint is due.
        """
        if session.write_due:  # a checkpoint's due included
            self.logger.flush()


#: weight histograms per run by default (``logging.histograms``; one per sample was a third of
#: a 64-member sweep's time)
HISTOGRAMS = 20

#: buckets of a weight histogram (torch's default, ~1,500 exponential buckets, cost 1 ms each)
HISTOGRAM_BINS = 64


def histogram_every(samples: int, count: int = HISTOGRAMS) -> int:
    """Log the weight histograms at every this many samples, from the first (at most ``count``
    of them per run); 0 where ``count`` is 0 (none).

    Args:
        samples: the run's samples, its start's included.
        count: histograms per run (``logging.histograms``).
    """
    if count <= 0:
        return 0
    return max(1, -(-samples // count))


def histogram_due(index: int, every: int) -> bool:
    """Whether the sample ``index`` (0: the start's) logs the weight histograms.

    Args:
        index: the sample's index in the run.
        every: :func:`histogram_every`'s spacing (0: never).
    """
    return every > 0 and index % every == 0


def open_run(logger: RunLogger, cfg: dict, error_dim: int, tracking: bool, optimal: bool = False) -> None:
    """What every run's event file starts with: the custom-scalars layout and the resolved
    config as text.

    Args:
        logger: the run's logger.
        cfg: the resolved config.
        error_dim: entries of the error e.
        tracking: whether the task tracks a reference.
        optimal: whether the problem has a known optimum.
    """
    logger.layout(error_dim, tracking, optimal)
    # what a chart's x-axis is: TensorBoard itself only says "step"
    logger.text("config", f"# step = simulated time in milliseconds ({int(round(cfg['duration'] * 1000))} = "
                          f"{cfg['duration']:g} s)\n" + dump(cfg))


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


#: evaluate's scores, shown in a run's HParams row once ``mwmr-torch evaluate`` has logged them
EVALUATE_METRICS = ("evaluate/ratio", "evaluate/learned_cost", "evaluate/optimal_cost", "evaluate/lqr_ratio")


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
