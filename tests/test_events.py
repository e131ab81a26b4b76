"""The event-file writer against TensorBoard's own protos, checksum and reader, and the
recorder's batched evaluation against evaluating every sample alone."""
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import CONFIGS
from tensorboard.backend.event_processing.event_file_loader import RawEventFileLoader
from tensorboard.compat.proto.event_pb2 import Event
from tensorboard.compat.proto.summary_pb2 import Summary
from tensorboard.compat.tensorflow_stub.pywrap_tensorflow import masked_crc32c as reference_crc

from mwmr_torch.core.config import load
from mwmr_torch.engine.problem import build
from mwmr_torch.io.events import EventFile, ScalarEncoder, event_bytes, masked_crc32c, varint
from mwmr_torch.io.recorder import Recorder, stack_rows
from mwmr_torch.io.tblog import RunLogger, log_sample, log_samples, sample_matrix, sample_scalars


@pytest.mark.parametrize("n", [0, 1, 127, 128, 300, 16_383, 16_384, 2**35 + 7])
def test_varint_is_protobufs(n):
    ev = Event.FromString(b"\x10" + varint(n))  # field 2 (step) is a varint
    assert ev.step == n


def test_varint_refuses_a_negative_number():
    with pytest.raises(ValueError, match="negative"):
        varint(-1)


@pytest.mark.parametrize("size", [0, 1, 7, 64, 3_000])
def test_checksum_is_tensorboards(size):
    data = np.random.default_rng(size).integers(0, 256, size, dtype=np.uint8).tobytes()
    assert masked_crc32c(data) == reference_crc(data)


def test_encoded_scalars_are_the_summary_proto():
    tags = ["critic/W00", "tracking/e1", "a" * 200, "control/tau3"]  # a tag longer than one varint byte
    values = [0.5, -3.25e-7, 1e30, float("nan")]
    got = Summary.FromString(ScalarEncoder(tags)(values))
    want = Summary(value=[Summary.Value(tag=t, simple_value=v) for t, v in zip(tags, values)])
    assert [v.tag for v in got.value] == tags
    assert [v.simple_value for v in got.value][:3] == [v.simple_value for v in want.value][:3]
    assert np.isnan(got.value[3].simple_value)
    same = Summary(value=[Summary.Value(tag=t, simple_value=v) for t, v in zip(tags, [1, 2.5, -3, 4])])
    assert ScalarEncoder(tags)([1, 2.5, -3, 4]) == same.SerializeToString()  # byte for byte


def test_rows_encoded_at_once_are_each_rows_own_encoding():
    enc = ScalarEncoder(["critic/W00", "b" * 130, "c"])
    values = np.random.default_rng(0).normal(size=(7, 3)) * 1e3
    assert enc.rows(values) == [enc(v) for v in values]
    with pytest.raises(ValueError, match="for 3 tags"):
        enc.rows(values[:, :2])


def _scalar_events(path):
    events = [Event.FromString(r) for r in RawEventFileLoader(str(next(Path(path).glob("events.*")))).Load()]
    # each tag's events in step order (the order across tags does not matter to TensorBoard)
    return sorted((v.tag, e.step, v.simple_value, v.histo.SerializeToString()) for e in events for v in e.summary.value)


def test_samples_logged_at_once_write_the_events_of_samples_logged_one_by_one(tmp_path):
    """The run's and the sweep's bulk logging (log_samples over the recorder's rows stacked, each member
    of a batch of two) against log_sample, sample by sample: the same events (each tag's in
    step order; the scalars of a block come before its histograms)."""
    p = build([load(CONFIGS / "repro_rho_pos.yaml"), load(CONFIGS / "repro_rho_pos.yaml", ["plant.slip=0.1"])])
    rec = Recorder()
    gen = torch.Generator().manual_seed(0)
    y = p.y0 + 0.01 * torch.randn(p.y0.shape, generator=gen)
    samples = [rec.add(0.05 * (i + 1), p.learner, y + 0.01 * i) for i in range(6)]
    block = stack_rows(rec.rows)
    for b in (0, 1):
        one, many = RunLogger(tmp_path / f"one{b}"), RunLogger(tmp_path / f"many{b}")
        for j, sample in enumerate(samples):
            member = {k: (v if k == "t" else v[b:b + 1]) for k, v in sample.items()}
            log_sample(one, float(sample["t"]), member, tracking=True, histograms=j % 3 == 0)
        log_samples(many, block, b, tracking=True, histograms=[0, 3])
        one.close(), many.close()
        assert _scalar_events(tmp_path / f"one{b}") == _scalar_events(tmp_path / f"many{b}")
        tags, values = sample_matrix(block, b, tracking=True)
        assert values.shape == (6, len(tags)) and np.array_equal(values[4], sample_scalars(samples[4], b, True)[1])
    assert {tag for tag, *_ in _scalar_events(tmp_path / "many1")} >= {"critic/weights", "actor/weights", "tracking/q1"}


def test_a_flush_s_block_is_its_rows_stacked():
    """Recorder.stacked: after a flush, the block the sinks log from is the rows stack_rows
    stacks (the same keys, shapes and values); after a sample recorded alone, or for another
    start, the rows themselves are stacked."""
    p = build(load(CONFIGS / "repro_rho_pos.yaml"))
    rec = Recorder()
    gen = torch.Generator().manual_seed(1)
    rec.add(0.0, p.learner, p.y0)
    for i in range(5):
        rec.keep(0.05 * (i + 1), p.y0 + 0.01 * torch.randn(p.y0.shape, generator=gen, dtype=p.y0.dtype))
    samples = rec.flush(p.learner)
    block, rows = rec.stacked(1), stack_rows(rec.rows, 1)
    assert block is rec.block[1] and len(samples) == 5
    assert block.keys() == rows.keys()
    for k in rows:
        assert block[k].shape == rows[k].shape and np.array_equal(block[k], rows[k]), k
    assert np.array_equal(rec.stacked(0)["t"], stack_rows(rec.rows)["t"])  # another start: the rows
    rec.add(0.3, p.learner, p.y0)
    assert rec.block is None and rec.stacked(6)["t"].shape == (1,)


def test_encoder_refuses_a_wrong_count():
    with pytest.raises(ValueError, match="3 values for 2 tags"):
        ScalarEncoder(["a", "b"])([1, 2, 3])


def test_event_bytes_are_the_event_proto():
    s = Summary(value=[Summary.Value(tag="x", simple_value=2.0)]).SerializeToString()
    ev = Event.FromString(event_bytes(s, 123_456, 1.7e9 + 0.25))
    assert (ev.step, ev.wall_time, ev.summary.value[0].tag, ev.summary.value[0].simple_value) == \
        (123_456, 1.7e9 + 0.25, "x", 2.0)


def test_event_file_reads_back_with_tensorboards_loader(tmp_path):
    f = EventFile(tmp_path / "run", purge_step=7)
    enc = ScalarEncoder(["a", "b"])
    for step in range(5):
        f.summary(enc([step, -step]), step, wall_time=100.0 + step)
    f.close()
    events = [Event.FromString(r) for r in RawEventFileLoader(str(f.path)).Load()]  # checks both checksums
    assert events[0].file_version == "brain.Event:2"
    assert events[2].session_log.status == events[2].session_log.START and events[2].step == 7
    scalars = [(e.step, [v.simple_value for v in e.summary.value]) for e in events[3:]]
    assert scalars == [(s, [float(s), float(-s)]) for s in range(5)]
    assert f.path.name.startswith("events.out.tfevents.")


def test_summaries_written_at_once_are_the_records_written_one_by_one(tmp_path):
    """EventFile.summaries (a sample flush's rows in one write) against summary() per row at the
    same time stamp: the same bytes after the files' own first record, and TensorBoard's reader
    checks both checksums of every record."""
    enc = ScalarEncoder(["a", "b"])
    rows = enc.rows(np.array([[s, -s / 3] for s in range(7)]))
    one, many = EventFile(tmp_path / "one"), EventFile(tmp_path / "many")
    for k, data in enumerate(rows):
        one.summary(data, 10 * k, wall_time=5.5)
    many.summaries(rows, [10 * k for k in range(7)], wall_time=5.5)
    one.close(), many.close()
    a, b = (RawEventFileLoader(str(f.path)).Load() for f in (one, many))
    a, b = list(a)[1:], list(b)[1:]  # the version records hold each file's own creation time
    assert a == b and len(b) == 7
    assert [Event.FromString(r).step for r in b] == [10 * k for k in range(7)]


def test_a_new_event_file_sorts_after_the_folders_earlier_ones(tmp_path):
    """TensorBoard reads a folder's files in name order; a resumed run's file must come last even
    when the run it resumes wrote its file in the same second from a process of larger pid."""
    import time

    run = tmp_path / "run"
    run.mkdir()
    killed = run / f"events.out.tfevents.{int(time.time()) + 5:010d}.host.999999999.0"  # later second, larger pid
    killed.write_bytes(b"")
    f = EventFile(run, purge_step=101)
    f.close()
    assert sorted(p.name for p in run.iterdir()) == [killed.name, f.path.name]


def test_a_flipped_byte_fails_tensorboards_checksum(tmp_path):
    """TensorBoard checks both checksums of every record: the intact file gives both events,
    one flipped payload byte loses the record (it reads as a truncated file)."""
    f = EventFile(tmp_path)
    f.summary(ScalarEncoder(["a"])([1.0]), 1)
    f.close()
    assert len(list(RawEventFileLoader(str(f.path)).Load())) == 2
    data = bytearray(f.path.read_bytes())
    data[-6] ^= 0xFF
    f.path.write_bytes(bytes(data))
    assert len(list(RawEventFileLoader(str(f.path)).Load())) == 1


@pytest.mark.parametrize("config, probing", [("repro_rho_pos.yaml", True), ("vl2010_nonlinear_extrapolation.yaml", False)])
def test_batched_samples_equal_samples_evaluated_alone(config, probing):
    """Probing on (each row at its own time), the extrapolation points' δ, every recorded key."""
    cfg = load(CONFIGS / config)
    L = build(cfg).learner
    y0 = build(cfg).y0
    gen = torch.Generator().manual_seed(0)
    states = [(0.37 * i + 0.01, y0 + 0.05 * torch.randn(y0.shape, generator=gen, dtype=y0.dtype)) for i in range(9)]
    alone, batched = Recorder(), Recorder()
    for t, y in states:
        alone.add(t, L, y)
        batched.keep(t, y)
    assert len(batched) == 9 and batched.rows == {}
    samples = batched.flush(L)
    assert len(samples) == 9 and len(batched) == 9 and not batched.pending
    a, b = alone.arrays(), batched.arrays()
    assert a.keys() == b.keys() and "u" in a
    for k in a:
        assert a[k].shape == b[k].shape, k
        np.testing.assert_allclose(b[k], a[k], rtol=1e-12, atol=1e-13, err_msg=k)
    noise = np.ptp(a["u"][:, 0, 0] - a["u_hat"][:, 0, 0])  # the probing noise differs from row to row
    assert noise > 1e-3 if probing else noise == 0
    if not probing:
        assert "delta_points_rms" in a


def redrawing(seed: int):
    """VL2010 with redrawn extrapolation points: its learner and start state, two recorders
    with its optimum, and a generator for states near the start."""
    p = build(load(CONFIGS / "vl2010_nonlinear_extrapolation.yaml", ["critic.extrapolation.resample=true"]))
    return p.learner, p.y0, Recorder(optimum=p.optimum), Recorder(optimum=p.optimum), torch.Generator().manual_seed(seed)


def test_samples_evaluated_between_redraws_and_recorded_later_equal_samples_recorded_at_once():
    """With redrawn points each sample is evaluated at once (its points change next); kept
    with ``defer`` and recorded at the next flush, every key equals the one recorded at once.
    The optimum's V̂ − V* comes along."""
    L, y0, at_once, later, gen = redrawing(seed=1)
    for i in range(5):
        t, y = 0.1 * i, y0 + 0.01 * torch.randn(y0.shape, generator=gen, dtype=y0.dtype)
        at_once.add(t, L, y)
        torch.testing.assert_close(later.add(t, L, y, defer=True), L(t, y), rtol=1e-14, atol=0)  # the next step's f
        assert L.extrapolation.at_log_time(i + 1)  # the points change between samples
    assert len(later) == 5 and later.rows == {}
    with pytest.raises(RuntimeError, match="flush"):
        later.keep(0.6, y0)
    samples = later.flush(L)
    assert len(samples) == 5 and not later.pending
    a, b = at_once.arrays(), later.arrays()
    assert a.keys() == b.keys() and {"delta_points_rms", "value_error"} <= a.keys()
    assert np.ptp(a["delta_points_rms"][:, 0]) > 0
    for k in a:
        assert a[k].shape == b[k].shape, k
        np.testing.assert_allclose(b[k], a[k], rtol=1e-12, atol=1e-13, err_msg=k)


def test_samples_whose_evaluation_comes_later_equal_samples_evaluated_at_once():
    """expect() keeps a sample until the loop's next call hands its evaluation (fill); one
    still waiting at flush is evaluated there; a second sample cannot be kept while one waits,
    and an evaluation at another time (a resumed run's first call) fills nothing."""
    L, y0, at_once, later, gen = redrawing(seed=2)
    for i in range(4):
        t, y = 0.1 * i, y0 + 0.01 * torch.randn(y0.shape, generator=gen, dtype=y0.dtype)
        at_once.add(t, L, y)
        later.expect(t, L, y)
        if i < 3:  # the last one waits for its evaluation until the flush
            with pytest.raises(RuntimeError, match="still waits"):
                later.expect(t + 0.05, L, y)
            assert not later.fill(t + 0.05, L.evaluate(t, y))
            assert later.fill(t, L.evaluate(t, y))
            assert not later.fill(t, L.evaluate(t, y))  # filled already
        assert L.extrapolation.at_log_time(i + 1) if i < 3 else True
    assert later.pending[-1].ev is None and len(later) == 4
    later.flush(L)
    a, b = at_once.arrays(), later.arrays()
    assert a.keys() == b.keys() and "delta_points_rms" in a
    for k in a:
        np.testing.assert_allclose(b[k], a[k], rtol=1e-13, atol=1e-15, err_msg=k)


def test_a_sample_with_redrawn_points_is_taken_at_the_points_of_the_interval_it_begins(tmp_path):
    """train redraws the points before it evaluates a sample, so that one evaluation is both
    the sample and the derivative the next interval starts from: the last sample's Bellman error
    over the points is the one at the points drawn for the interval after it (not those of the
    interval it ends), and the checkpoint's derivative is f(t, y) at those points."""
    from mwmr_torch.apps.train import train

    cfg = load(CONFIGS / "vl2010_nonlinear_extrapolation.yaml",
               ["critic.extrapolation.resample=true", "duration=0.5", "solver.compile=false"])
    run = train(cfg, tmp_path, progress=False)
    rows = np.load(run / "trajectory.npz")["delta_points_rms"][:, 0]
    ck = torch.load(run / "checkpoint.pt", weights_only=True)
    L = build(cfg).learner
    n = len(rows) - 1  # logging times after t = 0: the last sample's index is n − 1, its interval's n
    rms = {}
    for index in (n - 1, n):
        assert L.extrapolation.at_log_time(index)
        rms[index] = float(L.evaluate(ck["t"], ck["y"]).delta_points.pow(2).mean(-1).sqrt()[0])
    assert abs(rms[n] - rms[n - 1]) > 1e-6 * rms[n]  # the two draws tell apart
    assert rows[-1] == pytest.approx(rms[n], rel=1e-12)
    torch.testing.assert_close(ck["f"], L(ck["t"], ck["y"]), rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("config, sets", [("optimal_q1.yaml", ["critic.nu=0.5", "basis.times.degrees=[0]", "duration=1.0"]),
                                          ("repro_rho_pos.yaml", [])])
def test_a_sample_s_quantities_alone_equal_the_whole_evaluation_s(config, sets):
    """``evaluate(rates=False)`` (what kept samples are evaluated with) gives every field of
    the whole evaluation but ``dy``: with extrapolation points and a law with Γ and ν > 0
    (m² = 1 + νσᵀΓσ), and the paper's learner with probing (each row at its own time)."""
    p = build(load(CONFIGS / config, sets))
    L = p.learner
    gen = torch.Generator().manual_seed(3)
    y = p.y0.repeat(3, 1) + 0.01 * torch.randn((3, p.y0.shape[1]), generator=gen, dtype=p.y0.dtype)
    t = torch.tensor([[0.3], [1.1], [2.9]], dtype=y.dtype)
    whole, alone = L.evaluate(t, y), L.evaluate(t, y, rates=False)
    assert alone.dy is None and whole.dy is not None
    if "critic.nu=0.5" in sets:
        assert float(whole.m2.min()) > 1 + 1e-3 and whole.delta_points is not None
    for k in ("z", "u_hat", "u", "tau", "delta", "sigma", "m2", "delta_points"):
        if getattr(whole, k) is None:
            assert getattr(alone, k) is None, k
            continue
        np.testing.assert_allclose(getattr(alone, k), getattr(whole, k), rtol=1e-13, atol=1e-14, err_msg=k)


def test_a_float_only_time_falls_back_to_one_sample_at_a_time():
    cfg = load(CONFIGS / "repro_rho_pos.yaml")
    L = build(cfg).learner
    y0 = build(cfg).y0

    class FloatOnly(torch.nn.Module):  # a plugin's probing that takes a float time only
        def __init__(self, inner):
            super().__init__()
            self.inner = inner

        def forward(self, t):
            return self.inner(float(t))  # a tensor of many times cannot become a float
    L.probing = FloatOnly(L.probing)
    r = Recorder()
    for t in (0.1, 0.2, 0.3):
        r.keep(t, y0)
    samples = r.flush(L)
    assert [float(s["t"]) for s in samples] == [0.1, 0.2, 0.3]
    want = Recorder().add(0.2, L, y0)
    np.testing.assert_allclose(samples[1]["u"], want["u"], rtol=0, atol=0)


def test_truncate_refuses_unevaluated_samples():
    r = Recorder()
    r.keep(0.0, torch.zeros(1, 3))
    with pytest.raises(RuntimeError, match="flush"):
        r.truncate(0)
    with pytest.raises(ValueError, match="batch of one"):
        r.keep(0.0, torch.zeros(2, 3))


def test_sample_scalars_tags_line_up_with_values():
    cfg = load(CONFIGS / "repro_rho_pos.yaml")
    p = build(cfg)
    sample = Recorder().add(0.5, p.learner, p.y0)
    tags, values = sample_scalars(sample, 0, tracking=True)
    got = dict(zip(tags, values))
    assert len(tags) == len(values) == len(set(tags))
    assert got["tracking/q2"] == sample["x"][0, 1] and got["tracking/q2_ref"] == sample["xr"][0, 1]
    assert got["critic/W00"] == sample["Wc"][0, 0] and got["actor/W50"] == sample["Wa"][0, 50]
    assert got["control/u3"] == sample["u"][0, 2] and got["tracking/e6"] == sample["e"][0, 5]
    assert got["actor/weight_gap"] == pytest.approx(np.linalg.norm(sample["Wc"][0] - sample["Wa"][0]))


def test_sample_chunks_hold_exactly_the_rows_through_appends_truncation_and_a_crash(tmp_path):
    from mwmr_torch.io.checkpoint import CheckpointError, SampleLog

    rng = np.random.default_rng(0)
    rows = {"t": [], "x": []}

    def append(k):
        for _ in range(k):
            rows["t"].append(np.array(rng.random()))
            rows["x"].append(rng.random((1, 3)))

    def same(got, n):
        return set(got) == {"t", "x"} and all(np.array_equal(np.stack(got[k]), np.stack(rows[k][:n])) for k in rows)
    log = SampleLog(tmp_path)
    append(5)
    (first,) = log.write(rows, 3)
    assert first[:3] == [0, 3, 0]
    log.saved()
    size = (tmp_path / "samples.bin").stat().st_size
    log.write(rows, 5)  # only rows 3..5 are appended: a save costs its own rows
    log.saved()
    assert [c[:2] for c in log.chunks] == [[0, 3], [3, 5]] and same(log.read(), 5)
    assert (tmp_path / "samples.bin").stat().st_size < 2.2 * size
    append(4)
    chunks = log.write(rows, 9)
    log.saved()  # the checkpoint listing rows 0..9 is on disk
    append(2)
    SampleLog(tmp_path, chunks).write(rows, 11)  # a crash after this chunk, before its checkpoint
    resumed = SampleLog(tmp_path, chunks)  # what the checkpoint on disk lists
    assert same(resumed.read(), 9)
    resumed.write(rows, 11)  # over the unlisted chunk
    assert same(resumed.read(), 11) and (tmp_path / "samples.bin").stat().st_size == sum(c[3] for c in resumed.chunks)
    resumed.write(rows, 4)  # fewer rows than saved (a truncation): from the chunks within them on
    assert resumed.n == 4 and same(resumed.read(), 4) and same(SampleLog(tmp_path, chunks).read(), 9)
    (tmp_path / "samples.bin").write_bytes((tmp_path / "samples.bin").read_bytes()[:10])
    with pytest.raises(CheckpointError, match="truncated"):
        SampleLog(tmp_path, chunks).read()
