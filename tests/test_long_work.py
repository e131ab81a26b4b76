"""Long work survives: a sweep stopped (SIGTERM, kill -9) and resumed equals the uninterrupted
sweep member by member; its members are in TensorBoard while it runs; ``--resume`` refuses what
it cannot resume in one line, changing nothing; two sweeps into one folder at once."""
import csv
import hashlib
import json
import signal
import subprocess
import sys
import time

import pytest
from conftest import CONFIGS, cli
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

# two batches of 8 (two bases × four gains × two initial states), 30 checkpoints a batch, each written
SWEEP = f"""name: long
base: {CONFIGS / 'vl2010_nonlinear.yaml'}
set: {{duration: 3.0, checkpoint.every: 0.1, checkpoint.seconds: 0, solver.compile: false}}
grid:
  basis.degrees: [[2], [2, 4]]
  critic.eta_c: [2.0, 5.0, 10.0, 20.0]
  plant.x0: [[1.0, 1.0], [0.5, -1.0]]
"""


def members(folder):
    return sorted(p for p in folder.iterdir() if p.is_dir() and p.name[0].isdigit())


def summaries(folder):
    out = {}
    for member in members(folder):
        s = json.loads((member / "summary.json").read_text())
        s.pop("wall_seconds")
        out[member.name] = s
    return out


def table(folder):
    with open(folder / "sweep.csv") as fh:
        return list(csv.DictReader(fh))


def wait_for(path_glob, parent, proc, timeout=180):
    t0 = time.time()
    while not list(parent.glob(path_glob)):
        assert proc.poll() is None, proc.communicate()
        assert time.time() - t0 < timeout, f"no {path_glob} after {timeout} s"
        time.sleep(0.05)
    return list(parent.glob(path_glob))


def tree(folder):
    """Every file's bytes under folder (what 'nothing changed' means)."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*"))
            if p.is_file()}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("sweep")
    (d / "long.yaml").write_text(SWEEP)
    r = cli("sweep", str(d / "long.yaml"), "--out", str(d / "out"), "--no-progress")
    assert r.returncode == 0, r.stderr
    (folder,) = (d / "out").iterdir()
    return d / "long.yaml", folder


# kill -9 in the slow suite (the default keeps SIGTERM; tests/test_reliability.py kills a single run with -9)
@pytest.mark.parametrize("sig", [signal.SIGTERM, pytest.param(signal.SIGKILL, marks=pytest.mark.slow)], ids=["sigterm", "kill-9"])
def test_a_stopped_sweep_resumed_equals_the_uninterrupted_one(reference, tmp_path, sig):
    spec, ref = reference
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "mwmr_torch.cli", "sweep", str(spec), "--out", str(out), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    (ck,) = wait_for("*/.batches/001/checkpoint.pt", out, proc)  # the second batch is part-way
    folder = ck.parents[2]
    # while it runs: every member of the running batch is in TensorBoard, none has its summary yet
    running = [m for m in members(folder) if m.name[:3] >= "008"]
    assert len(running) == 8 and not any((m / "summary.json").exists() for m in running)
    acc = EventAccumulator(str(running[0]))
    acc.Reload()
    steps = [e.step for e in acc.Scalars("critic/W00")]
    assert steps[0] == 0 and steps[-1] >= 100  # simulated ms: logged beyond the start
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    if sig == signal.SIGTERM:
        assert proc.returncode == 143, err
        assert f"--resume {folder}" in err and "Traceback" not in err
        rows = table(folder)  # the tables of the members finished so far: the first batch
        assert len(rows) == 8 and {r["status"] for r in rows} == {"completed"}
    else:
        assert proc.returncode == -signal.SIGKILL
    first = {m.name: (m / "summary.json").read_bytes() for m in members(folder) if m.name[:3] < "008"}
    assert len(first) == 8
    r = cli("sweep", "--resume", str(folder), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "group 1/2" not in r.stderr and "group 2/2" in r.stderr  # only what was unfinished ran
    assert all((folder / name / "summary.json").read_bytes() == data for name, data in first.items())  # untouched
    got, want = summaries(folder), summaries(ref)
    assert [k[:3] for k in got] == [k[:3] for k in want]
    for (_, a), (_, b) in zip(sorted(got.items()), sorted(want.items())):
        assert a == b  # weights, state, nfev, status: identical
    assert len(table(folder)) == 16 and not (folder / ".batches").exists()
    # a member's curve has no stretch twice: TensorBoard drops what was logged after the checkpoint
    acc = EventAccumulator(str(running[0]))
    acc.Reload()
    steps = [e.step for e in acc.Scalars("critic/W00")]
    assert steps == sorted(set(steps)) and steps[-1] == 3000


def test_resume_refuses_what_it_cannot_resume_in_one_line_and_changes_nothing(reference, tmp_path):
    _, ref = reference
    train_run = tmp_path / "run"
    train_run.mkdir()
    (train_run / "config.yaml").write_text("name: x\n")
    damaged = tmp_path / "damaged"
    damaged.mkdir()
    (damaged / "plan.json").write_text("{not json")
    bench_like = tmp_path / "bench"
    bench_like.mkdir()
    (bench_like / "plan.json").write_text(json.dumps({"format": 1, "command": "bench", "members": [], "groups": []}))
    cases = [(tmp_path / "nowhere", "not a sweep folder"), (train_run, "has no plan.json"),
             (damaged, "damaged"), (bench_like, "is a bench folder"), (ref, "is complete")]
    for folder, message in cases:
        before = tree(folder) if folder.exists() else None
        r = cli("sweep", "--resume", str(folder))
        assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr, (folder, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1
        assert (tree(folder) if folder.exists() else None) == before
    r = cli("sweep", str(CONFIGS / "sweeps" / "slip_gain.yaml"), "--resume", str(ref))
    assert r.returncode == 2 and "either" in r.stderr


def test_two_sweeps_into_one_folder_at_once_do_not_touch_each_other(tmp_path):
    text = SWEEP.replace("duration: 3.0", "duration: 0.5").replace("[[2], [2, 4]]", "[[2]]").replace(
        "[2.0, 5.0, 10.0, 20.0]", "[2.0, 5.0]")
    (tmp_path / "s.yaml").write_text(text)
    cmd = [sys.executable, "-m", "mwmr_torch.cli", "sweep", str(tmp_path / "s.yaml"), "--out", str(tmp_path / "out"),
           "--no-progress"]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    a, b = sorted((tmp_path / "out").iterdir())
    sa, sb = summaries(a), summaries(b)
    assert len(sa) == len(sb) == 4 and len(table(a)) == len(table(b)) == 4
    assert [s["critic_weights"] for s in sa.values()] == [s["critic_weights"] for s in sb.values()]


@pytest.mark.slow
def test_a_killed_ray_worker_is_retried_from_its_batch_checkpoint_to_the_same_members(reference, tmp_path, ray_alone):
    pytest.importorskip("ray")
    spec, ref = reference
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "mwmr_torch.cli", "sweep", str(spec), "--out", str(out), "--backend", "ray",
                             "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for("*/.batches/00[01]/checkpoint.pt", out, proc, timeout=300)
    killed = subprocess.run(["pkill", "-9", "-f", "ray::run_job"], capture_output=True)
    assert killed.returncode == 0  # a worker died mid-job
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    (folder,) = out.iterdir()
    got, want = summaries(folder), summaries(ref)
    for (_, a), (_, b) in zip(sorted(got.items()), sorted(want.items())):
        assert a == b


@pytest.mark.slow
def test_a_ray_cluster_that_goes_away_stops_the_sweep_in_one_line_and_resume_finishes_it(reference, tmp_path, ray_alone):
    pytest.importorskip("ray")
    import os
    from pathlib import Path

    spec, ref = reference
    ray = str(Path(sys.executable).parent / "ray")
    port = "6391"
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    up = subprocess.run([ray, "start", "--head", "--port", port, "--num-cpus", "2", "--include-dashboard", "false"],
                        capture_output=True, text=True, env=env, timeout=120)
    assert up.returncode == 0, up.stderr
    out = tmp_path / "out"
    try:
        proc = subprocess.Popen([sys.executable, "-m", "mwmr_torch.cli", "sweep", str(spec), "--out", str(out), "--backend",
                                 "ray", "--address", f"127.0.0.1:{port}", "--no-progress"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        wait_for("*/plan.json", out, proc)
        time.sleep(3)  # the jobs are on the cluster
    finally:
        subprocess.run([ray, "stop", "--force"], capture_output=True, timeout=120, env=env)
    _, err = proc.communicate(timeout=300)
    (folder,) = out.iterdir()
    last = err.strip().splitlines()[-1]
    assert proc.returncode == 75 and f"lost the Ray cluster at 127.0.0.1:{port}" in last and f"--resume {folder}" in last
    r = cli("sweep", "--resume", str(folder), "--no-progress")  # here, without the cluster
    assert r.returncode == 0, r.stderr
    got, want = summaries(folder), summaries(ref)
    for (_, a), (_, b) in zip(sorted(got.items()), sorted(want.items())):
        assert a == b


@pytest.mark.slow
def test_two_processes_compiling_one_structure_at_once_share_one_package(tmp_path):
    import os

    env = dict(os.environ, MWMR_TORCH_CACHE=str(tmp_path / "cache"), OMP_NUM_THREADS="1")
    procs = [subprocess.Popen([sys.executable, "-m", "mwmr_torch.cli", "train", str(CONFIGS / "vl2010_nonlinear.yaml"),
                               "--set", "duration=2", "--set", "solver.compile=true", "--out", str(tmp_path / f"out{k}"),
                               "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for k in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=900)
        assert p.returncode == 0, err
    runs = [next((tmp_path / f"out{k}").iterdir()) for k in range(2)]
    a, b = (json.loads((r / "summary.json").read_text()) for r in runs)
    assert a["critic_weights"] == b["critic_weights"] and a["nfev"] == b["nfev"]
    packages = list((tmp_path / "cache").rglob("*.pt2"))
    assert len(packages) == 1 and not [p for p in packages if ".tmp" in p.name]
    assert not list((tmp_path / "cache").rglob("*.failed"))
