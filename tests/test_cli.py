"""The train command end to end, in subprocesses as a user runs it."""
import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import CONFIGS, UNSTABLE_PLANT, cli
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

SUMMARY_KEYS = {"status", "t_final", "x_final", "critic_weights", "actor_weights", "basis_exponents",
                "basis_coefficients", "cost", "nfev", "wall_seconds", "weight_gap", "n_accepted", "n_rejected"}


def only_run(parent):
    runs = list(parent.iterdir())
    assert len(runs) == 1, runs
    return runs[0]


def test_train_writes_a_complete_run_folder(tmp_path):
    r = cli("train", str(CONFIGS / "paper_rho_pos.yaml"), "--set", "duration=0.6", "--set", "logging.every=0.1",
            "--out", str(tmp_path), "--no-progress")
    assert r.returncode == 0, r.stderr
    run = only_run(tmp_path)
    assert run.name.startswith("paper_rho_pos-")
    names = sorted(p.name for p in run.iterdir())
    events = [n for n in names if n.startswith("events.out.tfevents")]
    assert len(events) == 1 and not any(p.is_dir() for p in run.iterdir()), names
    assert {"config.yaml", "summary.json", "trajectory.npz"} <= set(names)

    s = json.loads((run / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(s) and s["status"] == "completed" and s["t_final"] == 0.6
    assert len(s["critic_weights"]) == 51 and len(s["basis_exponents"]) == 51
    assert s["basis_coefficients"] == [0.5] * 51
    band = s["error_band"]
    assert band["from"] == pytest.approx(0.4) and len(band["min"]) == 3
    traj = np.load(run / "trajectory.npz")
    window = traj["t"] >= 0.4 - 1e-9
    assert band["max"][0] == pytest.approx(traj["e"][window, 0, 0].max())

    acc = EventAccumulator(str(run))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"critic/W00", "critic/W50", "actor/W00", "actor/W50", "critic/bellman_error", "actor/weight_gap",
            "tracking/e1", "tracking/e3", "control/tau1", "control/tau3"} <= tags
    steps = [e.step for e in acc.Scalars("critic/W00")]
    assert steps == [0, 100, 200, 300, 400, 500, 600]   # simulated time in ms
    assert acc.Scalars("critic/W00")[0].value == pytest.approx(200.0)
    cfg_text = (run / "config.yaml").read_text()
    assert "eta_c: 6.37" in cfg_text and "rtol" in cfg_text


def test_hparams_are_in_the_run_event_file(tmp_path):
    r = cli("train", str(CONFIGS / "vl2010_nonlinear.yaml"), "--set", "duration=0.2", "--out", str(tmp_path), "--no-progress")
    assert r.returncode == 0, r.stderr
    run = only_run(tmp_path)
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
    (event_file,) = run.glob("events.out.tfevents*")
    plugin_tags = {v.tag for ev in EventFileLoader(str(event_file)).Load() for v in ev.summary.value}
    assert "_hparams_/experiment" in plugin_tags and "_hparams_/session_start_info" in plugin_tags


def test_same_name_started_together_gets_two_folders(tmp_path):
    cmd = [sys.executable, "-m", "mwmr_torch.cli", "train", str(CONFIGS / "vl2010_nonlinear.yaml"),
           "--set", "duration=0.2", "--out", str(tmp_path), "--no-progress"]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE) for _ in range(2)]
    assert all(p.wait(timeout=300) == 0 for p in procs)
    runs = list(tmp_path.iterdir())
    assert len(runs) == 2 and all((r / "summary.json").exists() for r in runs)


def test_blow_up_is_reported_as_diverged_with_logs_kept(tmp_path):
    r = cli("train", *UNSTABLE_PLANT, "--out", str(tmp_path), "--no-progress")
    assert r.returncode == 1
    assert "diverged" in r.stderr and "Traceback" not in r.stderr
    run = only_run(tmp_path)
    s = json.loads((run / "summary.json").read_text())
    assert s["status"] == "diverged" and "blowup" in s["reason"]
    # e^{2t} passes 1e6 at t = ln(1e6)/2 ≈ 6.908 s, caught at the step where it happens
    assert 6.5 < s["t_final"] < 6.91 and s["t_diverged"] == pytest.approx(np.log(1e6) / 2, abs=0.05)
    assert list(run.glob("events.out.tfevents*")) and (run / "trajectory.npz").exists()


BAD = [
    (["--set", "critic.eta_cc=1"], "critic.eta_cc", "did you mean 'critic.eta_c'"),
    (["--set", "duration=abc"], "duration", "number"),
    (["--set", "duration=0"], "duration", "positive"),
    (["--set", "duration=-5"], "duration", "positive"),
    (["--set", "actor.eta_a1=-1"], "actor.eta_a1", "non-negative"),
    (["--set", "solver.rtol=-1e-6"], "solver.rtol", "positive"),
    (["--set", "cost.Q=[[1, 2], [2, 1]]"], "cost.Q", "positive semi-definite"),
    (["--set", "cost.Q=[[1, 0.5], [0, 1]]"], "cost.Q", "symmetric"),
    (["--set", "cost.Q=[1, 2, 3]"], "cost.Q", "2×2"),
    (["--set", "cost.R=0"], "cost.R", "positive definite"),
    (["--set", "critic.W0=[1, 2]"], "critic.W0", "3 numbers"),
    (["--set", "solver.method=rk5"], "solver.method", "one of"),
    (["--set", "plant.slip=0.1"], "plant.slip", "does not apply to vl2010"),
    (["--set", "basis.kind=paper51", "--set", "basis.degrees=null"], "basis.kind", "R¹²"),
    (["--set", "critic.beta=1.5"], "critic.beta", "[0, 1)"),
    (["--set", "nonsense"], "", "key.path=value"),
    (["--set", "plant.params={m: 3}"], "plant.params.m", "vl2010 takes no such argument"),
    (["--set", "plant.params=3"], "plant.params", "mapping"),
]


@pytest.mark.parametrize("extra,key,text", BAD)
def test_bad_config_is_one_clear_line_and_exit_2(tmp_path, extra, key, text):
    existing = tmp_path / "old-run"
    existing.mkdir()
    (existing / "summary.json").write_text("{}")
    r = cli("train", str(CONFIGS / "vl2010_nonlinear.yaml"), *extra, "--out", str(tmp_path), "--no-progress")
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert key in lines[0] and text in lines[0], lines[0]
    assert [p.name for p in tmp_path.iterdir()] == ["old-run"]
    assert (existing / "summary.json").read_text() == "{}"


def test_mecanum_specific_errors(tmp_path):
    for extra, text in ((["--set", "plant.slip=1.5"], "(−1, 1)"), (["--set", "plant.params.mass=3"], "plant.params.mass"),
                        (["--set", "plant.x0=[1, 2]"], "plant.x0")):
        r = cli("train", str(CONFIGS / "paper_rho_pos.yaml"), *extra, "--out", str(tmp_path))
        assert r.returncode == 2 and text in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not list(tmp_path.iterdir())


def test_missing_and_malformed_files(tmp_path):
    r = cli("train", str(tmp_path / "nope.yaml"), "--out", str(tmp_path))
    assert r.returncode == 2 and "not found" in r.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("duration: [1, 2\n")
    r = cli("train", str(bad), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "not valid YAML" in r.stderr and "Traceback" not in r.stderr
    bad.write_text("- 1\n- 2\n")
    r = cli("train", str(bad), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "mapping" in r.stderr
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = cli("train", str(CONFIGS / "vl2010_nonlinear.yaml"), "--set", "duration=0.1", "--out", str(blocker))
    assert r.returncode == 2 and "Traceback" not in r.stderr and str(blocker) in r.stderr


@pytest.mark.parametrize("args", [["train", "--bogus"], ["frobnicate"], [], ["diagnose", "x", "--window", "abc"]])
def test_bad_command_lines_are_one_line(args):
    r = cli(*args)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr


def test_step_size_underflow_is_diverged(tmp_path):
    r = cli("train", str(CONFIGS / "vl2010_nonlinear.yaml"), "--set", "solver.min_step=0.5", "--set", "solver.dt=0.1",
            "--set", "solver.compile=false", "--out", str(tmp_path), "--no-progress")
    assert r.returncode == 1 and "fell below the minimum" in r.stderr
    (run,) = tmp_path.iterdir()
    s = json.loads((run / "summary.json").read_text())
    assert s["status"] == "diverged" and "t = 0" in s["reason"] and s["t_final"] == 0.0
    assert (run / "checkpoint.pt").exists() and list(run.glob("events.out.tfevents*"))


def test_mlp_basis_runs_from_a_config(tmp_path):
    r = cli("train", str(CONFIGS / "paper_rho_pos.yaml"), "--set", "basis.kind=mlp", "--set", "basis.size=12",
            "--set", "basis.widths=[16]", "--set", "critic.W0=1.0", "--set", "actor.W0=1.0", "--set", "duration=0.5",
            "--out", str(tmp_path), "--no-progress")
    assert r.returncode == 0, r.stderr
    s = json.loads((only_run(tmp_path) / "summary.json").read_text())
    assert len(s["critic_weights"]) == 12 and "basis_exponents" not in s
    r = cli("train", str(CONFIGS / "vl2010_nonlinear.yaml"), "--set", "basis.kind=mlp", "--set", "basis.degrees=null",
            "--set", "basis.widths=[0]",
            "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "basis.widths" in r.stderr
