"""TensorBoard event files, written directly: what ``SummaryWriter`` writes, without its cost.

A run logs some 130 scalars at every sample. Through ``SummaryWriter`` that cost about a
millisecond a sample — building 130 protobuf messages, and a writer thread that checksums every
record in pure Python while holding the GIL — more than the integration of a sample. Here a
sample's scalars are encoded from a byte template made once per tag list (:class:`ScalarEncoder`)
and each record is checksummed by ``google-crc32c``'s C implementation, in the calling thread, so
a write error surfaces at the call that caused it.

The file is the format TensorBoard reads (TFRecord framing of ``Event`` protos): a version
record, then one record per event. Other summaries (text, histograms, layouts, hparams) are the
protos of ``torch.utils.tensorboard.summary``, serialized as they are.
"""
from __future__ import annotations

import itertools
import os
import socket
import struct
import time
from pathlib import Path

import numpy as np
from tensorboard.compat.proto.event_pb2 import Event, SessionLog

try:
    from google_crc32c import value as _crc32c
except ImportError:  # pragma: no cover - the dependency's own pure-Python fallback covers the same
    from tensorboard.compat.tensorflow_stub.pywrap_tensorflow import crc32c as _crc32c

_uid = itertools.count()


def masked_crc32c(data: bytes) -> int:
    """The masked CRC-32C of a TFRecord's length or payload.

    Args:
        data: the bytes.
    """
    crc = _crc32c(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def varint(n: int) -> bytes:
    """Protobuf's base-128 varint of a non-negative integer.

    Args:
        n: the integer (≥ 0).
    """
    if n < 0:
        raise ValueError(f"varint of a negative number: {n}")
    out = bytearray()
    while True:
        low, n = n & 0x7F, n >> 7
        out.append(low | (0x80 if n else 0))
        if not n:
            return bytes(out)


def record(event: bytes) -> bytes:
    """One TFRecord: the length, its masked CRC-32C, the payload and its masked CRC-32C.

    Args:
        event: the serialized event.
    """
    header = struct.pack("<Q", len(event))
    return header + struct.pack("<I", masked_crc32c(header)) + event + struct.pack("<I", masked_crc32c(event))


def event_bytes(summary: bytes, step: int, wall_time: float) -> bytes:
    """A serialized ``Event`` holding a serialized ``Summary`` (fields 1, 2 and 5 of event.proto).

    Args:
        summary: the serialized summary.
        step: the global step (≥ 0).
        wall_time: seconds since the epoch.
    """
    return b"\x09" + struct.pack("<d", wall_time) + b"\x10" + varint(step) + b"\x2a" + varint(len(summary)) + summary


class ScalarEncoder:
    """Serialized ``Summary`` protos of one fixed list of scalar tags: each ``Summary.Value`` is
    a fixed prefix (its tag) and its 4-byte ``simple_value``, so an encoding is a template copy
    with the values written into their slots.

    Args:
        tags: the tags, in the order values will come.
    """

    def __init__(self, tags):
        self.tags = tuple(tags)
        pieces, slots, pos = [], [], 0
        for tag in self.tags:
            name = tag.encode()
            value = b"\x0a" + varint(len(name)) + name + b"\x15"  # tag (field 1), simple_value (field 2, float)
            entry = b"\x0a" + varint(len(value) + 4) + value      # Summary.value (field 1)
            pieces.append(entry + bytes(4))
            slots.append(pos + len(entry))
            pos += len(entry) + 4
        self.template = np.frombuffer(b"".join(pieces), dtype=np.uint8).copy()
        self.slots = np.asarray(slots, dtype=np.int64)[:, None] + np.arange(4)

    def __call__(self, values) -> bytes:
        """The serialized summary of these values.

        Args:
            values: one number per tag, ``(len(tags),)``.
        """
        values = np.asarray(values, dtype="<f4").reshape(-1)
        if values.shape[0] != len(self.tags):
            raise ValueError(f"{values.shape[0]} values for {len(self.tags)} tags")
        buf = self.template.copy()
        buf[self.slots] = values.view(np.uint8).reshape(-1, 4)
        return buf.tobytes()

    def rows(self, values) -> list[bytes]:
        """The serialized summaries of many rows of values at once (one array operation for them
        all, not one per row).

        Args:
            values: one row per summary, ``(n, len(tags))``.
        """
        values = np.ascontiguousarray(values, dtype="<f4")
        if values.ndim != 2 or values.shape[1] != len(self.tags):
            raise ValueError(f"values of shape {values.shape} for {len(self.tags)} tags")
        n, width = values.shape[0], self.template.shape[0]
        buf = np.tile(self.template, (n, 1))
        buf[:, self.slots] = values.view(np.uint8).reshape(n, -1, 4)
        data = buf.tobytes()
        return [data[i * width:(i + 1) * width] for i in range(n)]


def _stamps(log_dir: Path) -> list[int]:
    """The time stamps in the names of the event files already in ``log_dir``."""
    out = []
    for p in log_dir.glob("events.out.tfevents.*"):
        field = p.name.split(".")[3] if p.name.count(".") >= 3 else ""
        if field.isdigit():
            out.append(int(field))
    return out


class EventFile:
    """One event file in ``log_dir``, named as ``SummaryWriter`` names its files; records are
    buffered and reach the disk at least every ``flush_secs`` (so TensorBoard follows a run live).

    Args:
        log_dir: the folder (made if missing).
        purge_step: on resume: TensorBoard hides the events of earlier files at steps ≥ this
            one (the stretch logged after the checkpoint that is logged again).
        flush_secs: the longest a record stays in the buffer.
    """

    def __init__(self, log_dir: str | Path, purge_step: int | None = None, flush_secs: float = 2.0):
        # TensorBoard reads a folder's files in name order: a file must sort after the ones there
        # (a resume within the second of the killed run, by a process of smaller pid, sorted
        # first, and its restart marker hid the old file's steps before the checkpoint)
        stamp = max([int(time.time())] + [s + 1 for s in _stamps(Path(log_dir))])
        name = f"events.out.tfevents.{stamp:010d}.{socket.gethostname()}.{os.getpid()}.{next(_uid)}"
        self.path = Path(log_dir) / name
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.flush_secs = flush_secs
        self._file = open(self.path, "ab")
        self._flushed = time.monotonic()
        self.write(Event(wall_time=time.time(), file_version="brain.Event:2").SerializeToString())
        if purge_step is not None:  # as SummaryWriter(purge_step=...) marks a restart
            self.write(Event(step=purge_step, file_version="brain.Event:2").SerializeToString())
            self.write(Event(step=purge_step, session_log=SessionLog(status=SessionLog.START)).SerializeToString())

    def write(self, event: bytes) -> None:
        """Append one serialized ``Event`` as a TFRecord.

        Args:
            event: the serialized event.
        """
        self._file.write(record(event))
        self._flush_due()

    def summaries(self, summaries, steps, wall_time: float | None = None) -> None:
        """Append many serialized ``Summary`` protos, one event each, in one write (a sample
        flush's hundreds of scalar rows: one record each cost ~45 µs of Python calls).

        Args:
            summaries: the serialized summaries.
            steps: one global step per summary.
            wall_time: the events' time stamp (now if None).
        """
        now = time.time() if wall_time is None else wall_time
        self._file.write(b"".join([record(event_bytes(s, int(k), now)) for s, k in zip(summaries, steps)]))
        self._flush_due()

    def _flush_due(self) -> None:
        if time.monotonic() - self._flushed > self.flush_secs:
            self.flush()

    def summary(self, summary: bytes, step: int, wall_time: float | None = None) -> None:
        """Append a serialized ``Summary`` at one step.

        Args:
            summary: the serialized summary (``Summary.SerializeToString()`` or a
                :class:`ScalarEncoder`'s).
            step: the global step.
            wall_time: the event's time stamp (now if None).
        """
        self.write(event_bytes(summary, step, time.time() if wall_time is None else wall_time))

    def flush(self) -> None:
        """Push the buffered records to the file (no arguments)."""
        self._file.flush()
        self._flushed = time.monotonic()

    def close(self) -> None:
        """Flush and close (no arguments)."""
        if not self._file.closed:
            try:
                self._file.flush()
            finally:
                self._file.close()
