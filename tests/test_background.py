"""A first run never waits on a compile (mwmr_torch/solvers/compiled/background.py): the run steps eagerly
while its loop compiles beside it, changes over at a sample with the same state, step size and
counters, and gives what an all-eager run gives; per-member batches swap their trial step
between windows; a compile still running when the run ends goes on alone and the next run
finds it cached (slow: a real compile)."""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest
import torch
from conftest import cli

from mwmr_torch.core.config import load
from mwmr_torch.engine.problem import build
from mwmr_torch.engine.simulation import log_times, simulate
from mwmr_torch.solvers.compiled import SteppingLoop, background, loop_report, rhs_tensors
from mwmr_torch.solvers.compiled import policy as loop_mod

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


class StandIn:
    """A PendingLoop whose 'compile' is ready after ``polls`` questions and loads the loop's
    own logic run eagerly (a CompiledLoop without a package): the changeover without a compiler."""

    polls = 5

    def __init__(self, build, load, budget, describe="", lock=None, then=None):
        self.asked, self.budget, self.describe, self.seconds = 0, budget, describe, 1.5
        self.loaded, self.then = None, then

    def ready(self):
        self.asked += 1
        return self.asked > self.polls

    def load(self):
        s, f = self.problem.solver, self.problem.learner
        lp = SteppingLoop(f, s.tableau, rhs_tensors(f)[0], f.slices["xr"].stop, s.controller)
        self.loaded = loop_mod.CompiledLoop(lp, lp, (s.rtol, s.atol, s.min_step), None, False, 0.0)
        return self.loaded


def _problem(*sets, members=None):
    base = ["duration=3", *sets]
    if members is None:
        return build(load(CONFIGS / "vl2010_nonlinear.yaml", base))
    return build([load(CONFIGS / "vl2010_nonlinear.yaml", base + [f"critic.eta_c={g}"]) for g in members])


def _simulate(p, duration=3.0):
    with torch.no_grad():
        return simulate(p.learner, p.solver, p.solver.init(p.learner, 0.0, p.y0), log_times(duration, 0.1, []),
                        lambda *a: False, lead=p.learner.slices["xr"].stop, blowup=1e6)


@pytest.fixture
def stand_in(monkeypatch, tmp_path):
    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path))
    monkeypatch.setattr(loop_mod, "AUTO_COMPILE_AFTER", 0.0)  # a 3-s run would compile
    made = []

    def make(*a, **k):
        got = StandIn(*a, **k)
        got.problem = made[-1]
        return got
    monkeypatch.setattr(background, "PendingLoop", make)
    return made


@pytest.mark.parametrize("polls", [0, 5, 28])
def test_a_run_changes_over_at_a_sample_and_gives_the_all_eager_run(stand_in, polls, monkeypatch):
    monkeypatch.setattr(StandIn, "polls", polls)
    p = _problem("solver.loop=stage")
    stand_in.append(p)
    got = _simulate(p)
    eager = _simulate(_problem("solver.compile=false"))
    report = loop_report(p.solver, p.learner)
    assert report["loop"] == "compiled" and report["loop_compiled_beside_seconds"] == 1.5
    # the changeover came after the polls' samples: the eager steps to there, the loop's after
    assert report["loop_changeover_t"] == pytest.approx(0.1 * (polls + 1))
    assert got.state.stats.as_dict() == eager.state.stats.as_dict()
    assert got.samples == eager.samples == [30]
    torch.testing.assert_close(got.state.y, eager.state.y, rtol=1e-11, atol=1e-13)


def test_a_compile_not_ready_at_the_end_is_reported_and_the_run_is_all_eager(stand_in, monkeypatch):
    monkeypatch.setattr(StandIn, "polls", 10_000)
    p = _problem("solver.loop=stage")
    stand_in.append(p)
    got = _simulate(p)
    eager = _simulate(_problem("solver.compile=false"))
    assert got.state.stats.as_dict() == eager.state.stats.as_dict()
    torch.testing.assert_close(got.state.y, eager.state.y, rtol=0, atol=0)
    report = loop_report(p.solver, p.learner)
    assert report["loop"] == "eager" and report["loop_reason"].startswith("compiling beside the run (dopri5, stage body)")
    assert "the next run finds it cached" in report["loop_reason"]


def test_compile_true_still_compiles_first_and_false_never(stand_in, monkeypatch):
    calls = []
    monkeypatch.setattr(loop_mod, "compiled_loop", lambda *a, **k: calls.append(k["quiet"]) or None)
    p = _problem("solver.compile=true", "solver.loop=stage")
    stand_in.append(p)
    assert loop_mod.loop_for(p.solver, p.learner, p.y0, p.learner.slices["xr"].stop, 3.0) is None
    assert calls == [False]  # one foreground try (not quiet), nothing beside
    assert loop_mod.compiling_beside(p.solver, p.learner) is None
    q = _problem("solver.compile=false")
    _simulate(q)
    assert calls == [False] and loop_report(q.solver, q.learner)["loop_reason"] == "solver.compile is false"


def test_a_long_run_compiles_its_loop_first(stand_in, monkeypatch):
    """Past STEP_LOOP_AFTER member-seconds (or STEP_LOOP_STATE entries) a run compiles first."""
    calls = []
    monkeypatch.setattr(loop_mod, "STEP_LOOP_AFTER", 1.0)  # a 3-s run is 'long'
    monkeypatch.setattr(loop_mod, "compiled_loop", lambda *a, **k: calls.append(k["quiet"]) or None)
    p = _problem()
    stand_in.append(p)
    assert loop_mod.loop_for(p.solver, p.learner, p.y0, p.learner.slices["xr"].stop, 3.0, background=True) is None
    assert loop_mod.compiling_beside(p.solver, p.learner) is None
    assert False in calls  # a compile tried in the foreground (not quiet)


@pytest.mark.parametrize("sets, upgrade_env, upgrades", [
    (("duration=60",), "1", True),            # 60 member-seconds ≥ UPGRADE_AFTER, solver.loop auto
    (("duration=3",), "1", False),            # a short run: the stage body is enough
    (("duration=60", "solver.loop=stage"), "1", False),  # the body the config asks for, no other
    (("duration=60",), "0", False),           # MWMR_TORCH_UPGRADE=0
])
def test_a_long_auto_run_follows_its_stage_body_with_the_whole_step(stand_in, monkeypatch, sets, upgrade_env, upgrades):
    monkeypatch.setenv("MWMR_TORCH_UPGRADE", upgrade_env)
    asked = []

    def stand_in_compile(f, loop, y, settings, build, members, quiet, budget, evaluation):
        asked.append((loop.unroll, build))
        loop_mod.LAST_REASON[0] = "not cached"
        return None
    monkeypatch.setattr(loop_mod, "compiled_loop", stand_in_compile)
    p = _problem(*sets)
    stand_in.append(p)
    duration = float(sets[0].split("=")[1])
    assert loop_mod.loop_for(p.solver, p.learner, p.y0, p.learner.slices["xr"].stop, duration, background=True) is None
    pend = loop_mod.compiling_beside(p.solver, p.learner)
    assert pend is not None and pend.describe == "dopri5, stage body"
    assert (pend.then is not None) == upgrades
    if upgrades:
        asked.clear()
        pend.then()  # what the process after the stage body's compiles: the whole step
        assert asked == [(True, True)]


@pytest.mark.parametrize("duration, upgrade_env, starts", [(60.0, "1", True), (3.0, "1", False), (60.0, "0", False)])
def test_a_run_that_finds_only_the_stage_body_cached_compiles_the_whole_step_for_later_runs(
        stand_in, monkeypatch, duration, upgrade_env, starts):
    monkeypatch.setenv("MWMR_TORCH_UPGRADE", upgrade_env)
    stage = object()

    def stand_in_compile(f, loop, y, settings, build, members, quiet, budget, evaluation):
        loop_mod.LAST_REASON[0] = "not cached"
        return None if loop.unroll or build else stage  # the stage body cached, the whole step not
    monkeypatch.setattr(loop_mod, "compiled_loop", stand_in_compile)
    started = []
    monkeypatch.setattr(background, "compile_alone", lambda build, budget, folder: started.append(build) or True)
    p = _problem(f"duration={duration}")
    got = loop_mod.loop_for(p.solver, p.learner, p.y0, p.learner.slices["xr"].stop, duration, background=True)
    assert got is stage  # the run steps through what is cached, at once
    assert len(started) == starts


def test_the_second_compile_runs_alone_at_the_lowest_priority_and_the_run_does_not_wait_for_it(tmp_path):
    """A real child: once the first build is done it starts the second in a process of its own
    (nice 19, under upgrade.lock) and exits, so the run sees it ready while the second goes on."""
    first, second = tmp_path / "first", tmp_path / "second"

    def build():
        first.write_text("done")
        return True

    def then():
        time.sleep(1.5)
        held = subprocess_free_lock_held(tmp_path / "upgrade.lock")
        second.write_text(f"{os.nice(0)} {held}")
        return True
    pend = background.PendingLoop(build, lambda: None, 30.0, "test", lock=tmp_path / "beside.lock", then=then)
    deadline = time.monotonic() + 20
    while not pend.ready() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert pend.ready() and first.exists() and not second.exists()  # ready before the second ended
    with pytest.raises(background.Busy):  # the second holds its lock ...
        os.close(background.take_lock(tmp_path / "upgrade.lock"))
    os.close(background.take_lock(tmp_path / "beside.lock"))  # ... and not the one a run waits on
    while not second.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    nice, held = second.read_text().split()
    assert int(nice) == 19 and held == "True"


def subprocess_free_lock_held(lock) -> bool:
    """Whether this process holds ``lock`` (a second open description of it cannot take it)."""
    try:
        os.close(background.take_lock(lock))
    except background.Busy:
        return True
    return False


def test_a_run_steps_on_one_thread_while_its_loop_compiles_beside_it(stand_in, monkeypatch):
    """While the compile runs beside it a run steps on one intra-op thread (two threads of small
    operations beside a busy core waited on each other: a 32-member sweep 2.5× slower), and gets
    its threads back once it changes over (and at its end in any case)."""
    monkeypatch.setattr(StandIn, "polls", 2)
    threads, seen = torch.get_num_threads(), []
    monkeypatch.setattr(torch, "set_num_threads", lambda n: seen.append(n))
    p = _problem("solver.loop=stage", members=(10.0, 3.0))
    stand_in.append(p)
    got = _simulate(p)
    report = loop_report(p.solver, p.learner)
    assert report["loop"] == "compiled" and 0 < report["loop_changeover_t"] < 3.0, report
    assert seen[-1] == threads and (threads == 1 or seen[0] == 1)
    eager = _simulate(_problem("solver.compile=false", members=(10.0, 3.0)))
    assert torch.equal(got.state.member_nfev, eager.state.member_nfev)


def test_one_compile_beside_a_run_at_a_time_on_a_machine(tmp_path, monkeypatch):
    """With the machine's lock held (another run's compile beside it), a run starts no process
    and compiles its own loop first, as without a compile beside it."""
    import fcntl

    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path))
    monkeypatch.setattr(loop_mod, "AUTO_COMPILE_AFTER", 0.0)
    monkeypatch.setattr(background, "_detach", lambda *a: pytest.fail("no process may start"))
    asked = []

    def stand_in_compile(f, loop, y, settings, build, members, quiet, budget, evaluation):
        asked.append(build)
        loop_mod.LAST_REASON[0] = "not cached"
        return None
    monkeypatch.setattr(loop_mod, "compiled_loop", stand_in_compile)
    (tmp_path / "loops").mkdir()
    fd = os.open(tmp_path / "loops" / "beside.lock", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        p = _problem("solver.loop=stage")
        assert loop_mod.loop_for(p.solver, p.learner, p.y0, p.learner.slices["xr"].stop, 3.0,
                                 background=True) is None
    finally:
        os.close(fd)
    assert asked == [False, True]  # the cache looked into, then a compile first (here: a stand-in that fails)
    assert loop_mod.compiling_beside(p.solver, p.learner) is None


def test_a_per_member_batch_swaps_its_trial_step_between_windows(stand_in, monkeypatch):
    monkeypatch.setattr(StandIn, "polls", 2)
    p = _problem("solver.loop=stage", members=(10.0, 3.0))
    stand_in.append(p)
    got = _simulate(p)
    eager = _simulate(_problem("solver.compile=false", members=(10.0, 3.0)))
    report = loop_report(p.solver, p.learner)
    assert report["loop"] == "compiled" and 0 < report["loop_changeover_t"] < 3.0
    assert torch.equal(got.state.member_nfev, eager.state.member_nfev)
    torch.testing.assert_close(got.state.y, eager.state.y, rtol=1e-11, atol=1e-13)


@pytest.mark.slow
def test_a_first_run_does_not_wait_and_the_next_run_is_compiled(tmp_path, monkeypatch, no_program_cache):
    """configs/vrabie2009.yaml from an empty cache: the run ends eagerly while its loop compiles
    beside it; the compile ends by itself (no process left), and the next run is compiled. (A
    real compile: with its program's package kept, the compile beside the run ends in seconds.)"""
    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path / "cache"))
    t0 = time.monotonic()
    first_run = cli("train", str(CONFIGS / "vrabie2009.yaml"), "--out", str(tmp_path / "runs"), process=True)
    returned = time.monotonic() - t0  # (its pipes read to their end: the compile holds none of them)
    assert first_run.returncode == 0, first_run.stderr
    assert "compiling the stepping loop of this problem beside the run" in first_run.stderr
    (first,) = (tmp_path / "runs").iterdir()
    summary = json.loads((first / "summary.json").read_text())
    assert summary["loop"] == "eager" and "beside the run" in summary["loop_reason"]
    assert summary["critic_weights"] == pytest.approx([0.5, 0.0, 1.0], abs=1e-6)
    deadline = time.monotonic() + 400
    loops = tmp_path / "cache" / "loops"
    while not list(loops.glob("dopri5-*.pt2")) and time.monotonic() < deadline:
        time.sleep(1)
    assert list(loops.glob("dopri5-*.pt2")), "the compile beside the run did not finish"
    assert time.monotonic() - t0 > returned + 5  # the run did not wait for it
    time.sleep(3)  # it exits once the package is in place
    assert not [pid for pid in os.listdir("/proc") if pid.isdigit() and _is_compile_of(pid, tmp_path)]
    assert cli("train", str(CONFIGS / "vrabie2009.yaml"), "--out", str(tmp_path / "runs2"), process=True).returncode == 0
    (second,) = (tmp_path / "runs2").iterdir()
    again = json.loads((second / "summary.json").read_text())
    assert again["loop"] == "compiled" and again["loop_compile_seconds"] == 0.0
    assert again["loop_structure"] == next(loops.glob("dopri5-*.pt2")).stem
    assert again["critic_weights"] == pytest.approx(summary["critic_weights"], rel=1e-6, abs=1e-9)


def _is_compile_of(pid: str, tmp_path) -> bool:
    try:
        env = Path(f"/proc/{pid}/environ").read_bytes()
    except OSError:
        return False
    return str(tmp_path / "cache").encode() in env


def test_a_wait_for_another_process_compiling_the_structure_is_told_and_reported(tmp_path, caplog):
    """A structure's lock held elsewhere (a compile beside an earlier run, still going): the
    process that needs the package says in one notice that it waits, and for how long at most,
    then takes the lock once it is free; a loop loaded after such a wait reports it in
    ``loop_waited_seconds`` (its compile seconds stay 0: this process compiled nothing)."""
    import threading
    import types

    from mwmr_torch.solvers.compiled import build as build_mod

    path = tmp_path / "dopri5-abc.pt2"
    held = background.take_lock(tmp_path / "dopri5-abc.lock")  # another open description: another holder
    threading.Timer(0.6, os.close, (held,)).start()
    caplog.set_level(1, logger=build_mod.__name__)
    t0 = time.monotonic()
    fd, waited = build_mod._structure_lock(path, 30.0)
    assert fd is not None and waited and time.monotonic() - t0 >= 0.5
    os.close(fd)
    told = [r.getMessage() for r in caplog.records if "another process is compiling" in r.getMessage()]
    assert len(told) == 1 and "dopri5-abc.pt2" in told[0] and "at most" in told[0]

    p = build(load(Path(__file__).resolve().parents[1] / "configs" / "vrabie2009.yaml"))
    loaded = types.SimpleNamespace(loop=types.SimpleNamespace(unroll=True), compiled_now=False, seconds=41.25,
                                   waited=41.25, path=path)
    p.solver.__dict__["_loops"] = {(id(p.learner), False): (p.learner, loaded)}
    report = loop_report(p.solver, p.learner)
    assert report["loop_waited_seconds"] == 41.25 and report["loop_compile_seconds"] == 0.0
    loaded.waited, loaded.seconds = 0.0, 0.004  # a package loaded without a wait: no wait reported
    assert loop_report(p.solver, p.learner)["loop_waited_seconds"] == 0.0
