"""What a run's event file holds, read back with TensorBoard's own loaders: the custom-scalars
layout, the config and summary as text, weight histograms, hparams — for train, a sweep's
members (one HParams row each) and compare's sub-runs."""
import json

import pytest
from conftest import CONFIGS, cli
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
from tensorboard.plugins.custom_scalar import layout_pb2


def events(run):
    (f,) = run.glob("events.out.tfevents*")
    return list(EventFileLoader(str(f)).Load())


def layout(run):
    """The custom-scalars layout: {category: {chart title: [tag regexes]}}."""
    for ev in events(run):
        for v in ev.summary.value:
            if v.metadata.plugin_data.plugin_name == "custom_scalars":
                pb = layout_pb2.Layout()
                pb.ParseFromString(v.tensor.string_val[0])
                return {c.title: {ch.title: list(ch.multiline.tag) for ch in c.chart} for c in pb.category}
    return None


def texts(run):
    acc = EventAccumulator(str(run), size_guidance={"tensors": 0})
    acc.Reload()
    return {tag: [e.tensor_proto.string_val[0].decode() for e in acc.Tensors(tag)] for tag in acc.Tags()["tensors"]
            if tag.endswith("/text_summary")}


@pytest.fixture(scope="module")
def tracking_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    r = cli("train", str(CONFIGS / "repro_rho_pos.yaml"), "--set", "duration=2", "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    (run,) = out.iterdir()
    return run


def test_train_run_holds_the_layout_texts_histograms_and_hparams(tracking_run):
    charts = layout(tracking_run)
    assert charts["critic"]["Ŵc: every weight"] == [r"^critic/W\d+$"]
    assert charts["actor"]["Ŵa: every weight"] == [r"^actor/W\d+$"]
    assert charts["tracking"]["position errors e_q"] == ["^tracking/e1$", "^tracking/e2$", "^tracking/e3$"]
    assert charts["tracking"]["q2 and its reference"] == ["^tracking/q2$", "^tracking/q2_ref$"]
    assert charts["control"]["plant input τ"] == [r"^control/tau\d+$"]
    assert r"^critic/bellman_error_points_rms$" in charts["critic"]["Bellman error δ, and its RMS at the extrapolation points"]
    acc = EventAccumulator(str(tracking_run), size_guidance={"histograms": 0, "scalars": 0})
    acc.Reload()
    scalars = set(acc.Tags()["scalars"])
    import re
    for chart in charts.values():  # every chart's regexes match logged tags
        for regexes in chart.values():
            if "points_rms" not in regexes[-1]:
                assert any(re.match(rx, tag) for rx in regexes for tag in scalars), regexes
    hist = acc.Histograms("critic/weights")
    assert 10 <= len(hist) <= 20 and hist[0].histogram_value.num == 51  # at most logging.histograms (20), 51 weights each
    t = texts(tracking_run)
    assert "name: repro_rho_pos" in t["config/text_summary"][0]
    summary = json.loads((tracking_run / "summary.json").read_text())
    assert '"status": "completed"' in t["summary/text_summary"][0] and str(summary["nfev"]) in t["summary/text_summary"][0]
    plugins = {v.metadata.plugin_data.plugin_name for ev in events(tracking_run) for v in ev.summary.value}
    assert {"hparams", "custom_scalars", "text", "histograms"} <= plugins


@pytest.mark.parametrize("count", [0, 3])
def test_the_weight_histograms_per_run_are_configurable(tmp_path, count):
    r = cli("train", str(CONFIGS / "vrabie2009.yaml"), "--set", "duration=1", "--set", f"logging.histograms={count}",
            "--set", "solver.compile=false", "--out", str(tmp_path), "--no-progress")
    assert r.returncode == 0, r.stderr
    (run,) = tmp_path.iterdir()
    acc = EventAccumulator(str(run), size_guidance={"histograms": 0})
    acc.Reload()
    got = acc.Histograms("critic/weights") if "critic/weights" in acc.Tags()["histograms"] else []
    assert len(got) == (3 if count == 3 else 0)  # 11 samples (the start's too): at 0, 4, 8


def test_sweep_members_are_rows_of_one_hparams_table(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text(f"name: hp\nbase: {CONFIGS / 'vl2010_nonlinear.yaml'}\nset: {{duration: 0.3}}\n"
                 "grid: {critic.eta_c: [5.0, 10.0, 20.0]}\n")
    r = cli("sweep", str(f), "--out", str(tmp_path / "out"))
    assert r.returncode == 0, r.stderr
    (sweep_dir,) = (tmp_path / "out").iterdir()
    members = sorted(p for p in sweep_dir.iterdir() if p.is_dir())
    from tensorboard.plugins.hparams import plugin_data_pb2

    seen = []
    for m in members:
        assert layout(m) is not None and "config/text_summary" in texts(m)
        for ev in events(m):
            for v in ev.summary.value:
                if v.tag == "_hparams_/session_start_info":
                    data = plugin_data_pb2.HParamsPluginData.FromString(v.metadata.plugin_data.content)
                    seen.append(data.session_start_info.hparams["critic.eta_c"].number_value)
    assert sorted(seen) == [5.0, 10.0, 20.0]  # one hparams session per member, with its own swept value


def test_compare_sub_runs_have_the_layout_and_a_row_each(tmp_path):
    r = cli("compare", str(CONFIGS / "compare_rho_pos.yaml"), "--set", "duration=1", "--set", "compare.controllers=[pd, lqr]",
            "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    (run,) = tmp_path.iterdir()
    subs = sorted(p for p in run.iterdir() if p.is_dir())
    assert [p.name for p in subs] == ["LQR", "PD", "actor_critic__29", "learned__this_paper"]
    table = json.loads((run / "comparison.json").read_text())["controllers"]
    for sub in subs:
        assert layout(sub)["control"]["plant input τ"] == [r"^control/tau\d+$"]
        (metrics,) = texts(sub)["metrics/text_summary"]
        name = next(n for n in table if "".join(ch if ch.isalnum() else "_" for ch in n).strip("_") == sub.name)
        assert json.loads("\n".join(line[4:] for line in metrics.splitlines()))["ISE"] == table[name]["ISE"]


def test_our_histograms_are_torchs_byte_for_byte():
    """``histogram_proto`` writes out torch's ``make_histogram`` (NumPy's equal bins, trimmed);
    checked on edge cases (constant, one value, values on the bin edges, integers, a huge
    spread) and on random vectors of every scale."""
    import numpy as np
    from torch.utils.tensorboard.summary import make_histogram

    from mwmr_torch.io.tblog import HISTOGRAM_BINS, histogram_proto

    rng = np.random.default_rng(0)
    cases = [np.full(51, 3.0), np.array([-1.0]), np.linspace(0, 1, 65), np.linspace(-2, 2, 129),
             rng.integers(-5, 5, 51).astype(float), np.r_[np.zeros(50), 1e-300], rng.standard_cauchy(273)]
    cases += [rng.normal(size=rng.integers(1, 300)) * 10 ** rng.uniform(-6, 6) for _ in range(300)]
    cases += [np.round(c, 1) for c in cases[-50:]]
    for c in cases:
        assert histogram_proto(c, HISTOGRAM_BINS).SerializeToString() == \
            make_histogram(c, HISTOGRAM_BINS).SerializeToString()
    with pytest.raises(ValueError, match="not finite"):
        histogram_proto(np.array([1.0, np.nan]), HISTOGRAM_BINS)


def test_a_regulation_run_logs_its_state_and_its_input_not_the_robots_names(tmp_path):
    r = cli("train", str(CONFIGS / "vl2010_nonlinear.yaml"), "--set", "duration=0.5", "--out", str(tmp_path),
            "--no-progress")
    assert r.returncode == 0, r.stderr
    (run,) = tmp_path.iterdir()
    acc = EventAccumulator(str(run))
    acc.Reload()
    scalars = set(acc.Tags()["scalars"])
    assert {"state/x1", "state/x2", "control/u1"} <= scalars
    assert not any(t.startswith(("tracking/", "control/tau")) for t in scalars), sorted(scalars)
    charts = layout(run)
    assert "tracking" not in charts and charts["state"]["state x"] == ["^state/x1$", "^state/x2$"]
    assert charts["control"] == {"input u (with probing)": [r"^control/u\d+$"]}
    traj = __import__("numpy").load(run / "trajectory.npz")
    assert acc.Scalars("state/x2")[-1].value == __import__("pytest").approx(float(traj["x"][-1, 0, 1]), rel=1e-6)


def test_a_runs_hparams_hold_the_keys_that_apply_and_evaluates_scores(tracking_run, tmp_path):
    from tensorboard.plugins.hparams import plugin_data_pb2

    def hparams(run):
        keys, metrics = None, None
        for ev in events(run):
            for v in ev.summary.value:
                if v.tag == "_hparams_/session_start_info":
                    keys = set(plugin_data_pb2.HParamsPluginData.FromString(v.metadata.plugin_data.content)
                               .session_start_info.hparams)
                elif v.tag == "_hparams_/experiment":
                    exp = plugin_data_pb2.HParamsPluginData.FromString(v.metadata.plugin_data.content).experiment
                    metrics = {m.name.tag for m in exp.metric_infos}
        return keys, metrics

    keys, metrics = hparams(tracking_run)
    # repro_rho_pos: the paper's 51-term basis (no polynomial options), no extrapolation, paper probing
    assert {"basis.kind", "critic.eta_c", "plant.slip", "probing.scale", "critic.extrapolation.points"} <= keys
    assert not keys & {"basis.degrees", "basis.centres", "basis.widths", "critic.extrapolation.box", "plant.A",
                       "compare.controllers", "probing.amplitudes"}, sorted(keys)
    assert {"final/cost", "evaluate/ratio", "evaluate/lqr_ratio", "evaluate/optimal_cost"} <= metrics
    # a regulation run with points and a polynomial basis: its own keys
    r = cli("train", str(CONFIGS / "vl2010_nonlinear_extrapolation.yaml"), "--set", "duration=0.3", "--out",
            str(tmp_path), "--no-progress")
    assert r.returncode == 0, r.stderr
    (run,) = tmp_path.iterdir()
    keys, _ = hparams(run)
    assert {"basis.degrees", "critic.extrapolation.box", "critic.extrapolation.eta_c2"} <= keys
    assert not keys & {"plant.slip", "basis.centres", "plant.A"}, sorted(keys)


def test_the_value_error_over_the_region_is_logged_at_the_histograms_rate(tmp_path):
    """VL2010 (V* = ½x₁² + x₂², basis x₁², x₁x₂, x₂²): rms(V̂ − V*)/rms V* on the 41×41 grid of
    |x_i| ≤ ‖x0‖∞ = 1, computed here by hand from the recorded Ŵc."""
    import numpy as np

    r = cli("train", str(CONFIGS / "vl2010_nonlinear_extrapolation.yaml"), "--set", "duration=2",
            "--set", "logging.histograms=5", "--out", str(tmp_path), "--no-progress")
    assert r.returncode == 0, r.stderr
    (run,) = tmp_path.iterdir()
    acc = EventAccumulator(str(run))
    acc.Reload()
    logged = acc.Scalars("critic/value_error_region")
    assert len(logged) == 5 and logged[0].step == 0
    traj = np.load(run / "trajectory.npz")
    g = np.linspace(-1, 1, 41)
    x1, x2 = (a.reshape(-1) for a in np.meshgrid(g, g, indexing="ij"))
    V = 0.5 * x1**2 + x2**2
    for ev in logged:
        (k,) = np.flatnonzero(np.isclose(traj["t"], ev.step / 1000))
        W = traj["Wc"][k, 0]
        want = np.sqrt(np.mean((W[0] * x1**2 + W[1] * x1 * x2 + W[2] * x2**2 - V) ** 2)) / np.sqrt(np.mean(V**2))
        assert ev.value == pytest.approx(want, rel=1e-5)  # float32 in the event file
    assert logged[-1].value < 0.1 * logged[0].value  # the critic learns V* on the region
    assert layout(run)["critic"]["rms(V̂ − V*) / rms V* over the region"] == [r"^critic/value_error_region$"]


@pytest.mark.parametrize("seconds,every_call,written", [(1e9, False, 0.0), (0.0, True, 0.0), (1e9, False, 1e9)])
def test_the_session_tells_every_sink_when_to_write(monkeypatch, seconds, every_call, written):
    """One clock for every sink (the run's TensorBoard file, a sweep's live logs): a write is due
    at each checkpoint written and once FLUSH_SECONDS have passed since the last one — with a clock that
    never runs out, exactly at the checkpoints; with none, after every sample. A checkpoint is
    written where ``checkpoint.seconds`` passed since the last one: with 1e9 none on the way."""
    from mwmr_torch.core.config import load
    from mwmr_torch.engine import session as session_mod
    from mwmr_torch.engine.problem import build
    from mwmr_torch.io.recorder import Recorder

    monkeypatch.setattr(session_mod, "FLUSH_SECONDS", seconds)
    cfg = load(CONFIGS / "vl2010_nonlinear.yaml", ["duration=1.0", "checkpoint.every=0.3", f"checkpoint.seconds={written}",
                                                   "solver.compile=false"])
    problem = build(cfg)
    seen = []

    class Spy(session_mod.Sink):
        def after(self, session, i, outcome, due):
            seen.append((due, session.write_due))

    s = session_mod.RunSession(problem, cfg, Recorder(None, problem.optimum))
    s.run([Spy()])
    # samples at 0.1 … 1.0; checkpoints at 0.3, 0.6, 0.9 (landed on either way: the steps are the same)
    assert len(seen) == 10 and sum(d for d, _ in seen) == (0 if written else 3)
    assert all(w == (True if every_call else d) for d, w in seen), seen


def test_checkpoint_seconds_change_what_is_written_not_the_steps(tmp_path):
    """A run that writes every checkpoint and one that writes none on the way (checkpoint.seconds
    beyond its length) take the same steps to the same end; the first wrote its 3 chunks of
    samples on the way, the other one, with the end's checkpoint."""
    import numpy as np
    import torch

    got = {}
    for seconds in (0, 1e9):
        out = tmp_path / str(seconds)
        r = cli("train", str(CONFIGS / "vl2010_nonlinear.yaml"), "--set", "duration=1.0", "--set", "checkpoint.every=0.3",
                "--set", f"checkpoint.seconds={seconds}", "--set", "solver.compile=false", "--out", str(out), "--no-progress")
        assert r.returncode == 0, r.stderr
        (run,) = out.iterdir()
        ck = torch.load(run / "checkpoint.pt", weights_only=True)
        got[seconds] = (json.loads((run / "summary.json").read_text()), len(ck["chunks"]), np.load(run / "trajectory.npz"))
    (a, chunks_a, ta), (b, chunks_b, tb) = got[0], got[1e9]
    assert (chunks_a, chunks_b) == (4, 1)  # 0.3, 0.6, 0.9 and the end; the end alone
    assert a["nfev"] == b["nfev"] and a["critic_weights"] == b["critic_weights"]
    assert np.array_equal(ta["x"], tb["x"]) and np.array_equal(ta["t"], tb["t"])
