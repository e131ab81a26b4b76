"""mwmr-torch report on a short run."""
import pytest
from conftest import CONFIGS, cli
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    r = cli("train", str(CONFIGS / "paper_rho_pos.yaml"), "--set", "duration=1.5", "--set", "probing.until=1.0",
            "--set", "logging.every=0.1", "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    (run,) = out.iterdir()
    return run


def test_report_writes_figures_and_attaches_them(short_run):
    r = cli("report", str(short_run))
    assert r.returncode == 0, r.stderr
    figs = short_run / "figures"
    for name in ("tracking", "weights", "learning"):
        png = figs / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    acc = EventAccumulator(str(short_run))
    acc.Reload()
    assert {"figures/tracking", "figures/weights", "figures/learning"} <= set(acc.Tags()["images"])
    assert not any(p.is_dir() for p in short_run.iterdir() if p.name != "figures")


def test_report_on_regulation_run(tmp_path):
    r = cli("train", str(CONFIGS / "vl2010_nonlinear.yaml"), "--set", "duration=0.5", "--out", str(tmp_path), "--no-progress")
    assert r.returncode == 0
    (run,) = tmp_path.iterdir()
    assert cli("report", str(run)).returncode == 0
    assert (run / "figures" / "tracking.png").exists()


def test_report_bad_folders(tmp_path):
    r = cli("report", str(tmp_path / "missing"))
    assert r.returncode == 2 and "not a run folder" in r.stderr and "Traceback" not in r.stderr
    (tmp_path / "half").mkdir()
    (tmp_path / "half" / "config.yaml").write_text("name: x\n")
    r = cli("report", str(tmp_path / "half"))
    assert r.returncode == 2 and "summary.json" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "half" / "figures").exists()


def test_table_lists_runs(short_run):
    r = cli("table", str(short_run.parent))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[0].startswith("| run | ρ | status") and len(lines) == 3
    assert short_run.name in lines[2] and "completed" in lines[2]
    assert cli("table", str(short_run.parent / "nothing-here")).returncode == 2
