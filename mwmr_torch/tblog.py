"""TensorBoard logging of a run into the run folder's own event file.

Tags use uniform namespaces: ``critic/…``, ``actor/…``, ``tracking/…``, ``control/…``,
``cost/…`` and ``solver/…``.
"""
from __future__ import annotations

from pathlib import Path

import contextlib
import threading
import time

import numpy as np
from tensorboard.compat.proto.summary_pb2 import Summary
from torch.utils.tensorboard import SummaryWriter
from torch.utils.tensorboard.summary import hparams as hparams_summary

from .atomic import WriteError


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
    reports the same error as one line (:class:`~mwmr_torch.atomic.WriteError`) at its next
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
