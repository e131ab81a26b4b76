"""The intra-op threads a run steps with (mwmr_torch/core/threads.py): one for a single
member, torch's setting for a batch, ``MWMR_TORCH_THREADS`` where set; restored after a run;
a bad value refused before anything is written."""
import json

import pytest
import torch
from conftest import CONFIGS, cli

from mwmr_torch.core.config import ConfigError, load
from mwmr_torch.core.threads import THREADS_ENV, env_threads, intra_op_threads, job_threads, run_threads


@pytest.fixture
def two_threads():
    """torch set to two threads (the run must take one and give two back)."""
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


def test_a_single_member_takes_one_thread_and_a_batch_keeps_torchs(monkeypatch):
    monkeypatch.delenv(THREADS_ENV, raising=False)
    assert env_threads() is None and run_threads(1) == 1 and run_threads(64) is None and job_threads() == 1
    monkeypatch.setenv(THREADS_ENV, "3")
    assert env_threads() == 3 and run_threads(1) == 3 and run_threads(64) == 3 and job_threads() == 3
    monkeypatch.setenv(THREADS_ENV, " ")
    assert env_threads() is None


@pytest.mark.parametrize("raw", ["two", "0", "-1", "1.5"])
def test_a_bad_thread_count_is_one_clear_error(monkeypatch, raw):
    monkeypatch.setenv(THREADS_ENV, raw)
    for ask in (env_threads, job_threads, lambda: run_threads(1)):
        with pytest.raises(ConfigError, match=f"{THREADS_ENV} must be a positive integer.*{raw!r}"):
            ask()


def test_the_setting_before_comes_back_even_after_an_error(two_threads):
    with intra_op_threads(1) as n:
        assert n == 1 and torch.get_num_threads() == 1
    assert torch.get_num_threads() == 2
    with pytest.raises(RuntimeError, match="boom"), intra_op_threads(1):
        raise RuntimeError("boom")
    assert torch.get_num_threads() == 2
    with intra_op_threads(None) as n:
        assert n == 2


@pytest.mark.parametrize("env,expected", [(None, 1), ("2", 2)])
def test_a_run_steps_with_its_threads_says_so_and_restores_torchs(tmp_path, monkeypatch, two_threads, env, expected):
    from mwmr_torch.apps.train import train

    if env is None:
        monkeypatch.delenv(THREADS_ENV, raising=False)
    else:
        monkeypatch.setenv(THREADS_ENV, env)
    seen = []
    import mwmr_torch.apps.train as train_mod

    steps = train_mod._steps
    monkeypatch.setattr(train_mod, "_steps", lambda *a: (seen.append(torch.get_num_threads()), steps(*a))[1])
    run = train(load(CONFIGS / "vl2010_nonlinear.yaml", ["duration=0.2", "solver.compile=false"]), tmp_path, progress=False)
    assert seen == [expected]
    assert json.loads((run / "summary.json").read_text())["threads"] == expected
    assert torch.get_num_threads() == 2


def test_the_cli_refuses_a_bad_thread_count_before_writing_anything(tmp_path, monkeypatch):
    monkeypatch.setenv(THREADS_ENV, "many")
    r = cli("train", str(CONFIGS / "vl2010_nonlinear.yaml"), "--set", "duration=0.2", "--out", str(tmp_path / "runs"),
            "--no-progress")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [f"mwmr-torch: error: {THREADS_ENV} must be a positive integer "
                                             "(intra-op threads), got 'many'"]
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())
