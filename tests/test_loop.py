"""The compiled stepping loop (mwmr_torch/solvers/compiled/) gives what the eager steppers give:
the loop's logic run eagerly against Dopri5/RK4/Euler step by step (every method, with and
without divergence), then the compiled package against the eager engine, its cache (one
package for every slip and gain of a structure) and its fallback."""
from __future__ import annotations

import math
import time
import types
import warnings
from pathlib import Path

import pytest
import torch

from mwmr_torch.core.config import load
from mwmr_torch.engine.problem import build
from mwmr_torch.engine.simulation import log_times, simulate
from mwmr_torch.solvers import Status
from mwmr_torch.solvers import compiled as loop_mod
from mwmr_torch.solvers.base import LANDED
from mwmr_torch.solvers.compiled import SteppingLoop, loop_for, loop_report, policy, rhs_tensors
from mwmr_torch.solvers.compiled import build as compile_build

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


UNSTABLE = ("plant.A=[[2.0]]", "plant.B=[1.0]", "plant.x0=[1.0]", "critic.W0=0", "actor.W0=0", "critic.eta_c=0",
            "actor.eta_a1=0", "probing.kind=none")  # x = e^{2t}


def problem(*overrides, config="vl2010_nonlinear.yaml"):
    if overrides and overrides[0] == "unstable":
        overrides, config = UNSTABLE + overrides[1:], "vl2010_linear_f16.yaml"
    return build(load(CONFIGS / config, list(overrides)))


def run(p, duration, every=0.1, compiled=None, on_sample=lambda *a: False, **kw):
    """The engine's outcome; ``compiled``: a CompiledLoop-like object forced in (else eager);
    ``kw``: more of simulate's arguments."""
    cfg = p.configs[0]
    with torch.no_grad():
        state = p.solver.init(p.learner, 0.0, p.y0)
        if compiled is not None:
            p.solver.__dict__["_loops"] = {(id(p.learner), False): (p.learner, compiled)}
        else:
            p.solver.compile = False
        return simulate(p.learner, p.solver, state, log_times(duration, every, []), on_sample,
                        lead=p.learner.slices["xr"].stop, blowup=cfg["solver"]["blowup"], **kw)


class EagerLoop(loop_mod.CompiledLoop):
    """The loop's own logic, run eagerly (``torch.while_loop`` as a Python loop)."""

    def __init__(self, p, max_iterations=1_000_000, unroll=False, samples=0):
        s, f = p.solver, p.learner
        names = rhs_tensors(f)[0]
        lead = f.slices["xr"].stop
        adaptive = s.tableau.e is not None
        lp = SteppingLoop(f, s.tableau, names, lead, s.controller if adaptive else None, max_iterations, unroll,
                          samples=samples)
        settings = (s.rtol, s.atol, s.min_step) if adaptive else (0.0, 0.0, 0.0)
        self.calls = 0

        def call(tensors, *args):
            self.calls += 1
            return lp(tensors, *args)
        super().__init__(call, lp, settings, None, False, 0.0)


# (method, its settings, seconds simulated: the fixed steps' 100-500 steps a second need less)
METHODS = [("dopri5", [], 3.0), ("rk4", ["solver.dt=0.01"], 1.0), ("euler", ["solver.dt=0.002"], 1.0)]
# the stage body and the whole step, each also landing on 4 logging times per call
BODIES = pytest.mark.parametrize("unroll,samples", [(False, 0), (True, 0), (False, 4), (True, 4)],
                                 ids=["stage", "step", "stage-samples", "step-samples"])


@BODIES
@pytest.mark.parametrize("method,extra,duration", METHODS)
def test_the_loop_takes_the_eager_steps(method, extra, duration, unroll, samples):
    sets = [f"solver.method={method}", *extra]
    eager = run(problem(*sets), duration)
    loop = EagerLoop(problem(*sets), unroll=unroll, samples=samples)
    looped = run(problem(*sets), duration, compiled=loop)
    intervals = round(duration / 0.1)
    assert loop.calls >= (intervals // samples if samples else intervals)  # a call per logging interval (or per 4)
    assert looped.state.stats.as_dict() == eager.state.stats.as_dict()
    assert looped.status == eager.status == [Status.COMPLETED]
    torch.testing.assert_close(looped.state.y, eager.state.y, rtol=1e-12, atol=1e-14)


@BODIES
def test_an_iteration_cap_only_splits_the_call(unroll, samples):
    eager = run(problem(), 1.0)
    loop = EagerLoop(problem(), max_iterations=7, unroll=unroll, samples=samples)  # stops mid-step (or after a step), goes on
    looped = run(problem(), 1.0, compiled=loop)
    assert loop.calls > 10 * 2
    assert looped.state.stats.as_dict() == eager.state.stats.as_dict()
    torch.testing.assert_close(looped.state.y, eager.state.y, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("sets,status", [
    (["unstable", "solver.blowup=100"], Status.BLOWUP),                  # e^{2t} passes 100 at t = 2.30
    (["solver.min_step=0.5", "solver.dt=0.1"], Status.STEP_UNDERFLOW),  # refused before the first trial
    (["solver.min_step=0.01"], Status.STEP_UNDERFLOW),                  # refused after a rejection
])
@BODIES
def test_the_loop_stops_where_the_eager_engine_stops(sets, status, unroll, samples):
    eager = run(problem(*sets), 5.0)
    looped = run(problem(*sets), 5.0, compiled=EagerLoop(problem(*sets), unroll=unroll, samples=samples))
    assert eager.status == looped.status == [status]
    assert looped.t_diverged == eager.t_diverged and looped.reason == eager.reason
    assert looped.samples == eager.samples
    if status == Status.BLOWUP:
        assert math.log(100) / 2 <= eager.t_diverged[0] < math.log(100) / 2 + 0.1  # the step that crosses
    torch.testing.assert_close(looped.state.y, eager.state.y, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("unroll", [True, False], ids=["step", "stage"])
@pytest.mark.parametrize("window", [None, 3])
def test_a_loop_landing_on_several_times_per_call_takes_each_sample_of_the_eager_engine(window, unroll):
    """The whole step landing on up to 4 logging times per call: every sample (its time and
    state) is the eager engine's, and the state is one to resume from (``after_sample``) where
    each window of logging intervals ends, as per-member windows are (a checkpoint's times)."""
    def sampled(p, compiled=None):
        seen, resumable = [], []
        out = run(p, 2.0, compiled=compiled, on_sample=lambda i, t, y, alive: seen.append((t, y.clone())) and False,
                  window=window, after_sample=lambda i, o: resumable.append((i, o.state.t, o.state.y.clone())))
        return out, seen, resumable

    eager, seen_e, res_e = sampled(problem())
    loop = EagerLoop(problem(), unroll=unroll, samples=4)
    looped, seen_l, res_l = sampled(problem(), loop)
    assert [t for t, _ in seen_l] == [t for t, _ in seen_e] and len(seen_e) == 20
    for (_, a), (_, b) in zip(seen_l, seen_e):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-14)
    assert looped.state.stats.as_dict() == eager.state.stats.as_dict()
    ends = [3, 6, 9, 12, 15, 18, 20] if window == 3 else [4, 8, 12, 16, 20]  # calls of at most 4, cut at windows
    assert loop.calls == len(ends) and [i + 1 for i, _, _ in res_l] == ends
    for i, t, y in res_l:  # each a state at its logging time, as the eager engine's there
        j = next(k for k, (ie, _, _) in enumerate(res_e) if ie == i)
        assert t == res_e[j][1]
        torch.testing.assert_close(y, res_e[j][2], rtol=1e-12, atol=1e-14)


def test_after_a_changeover_the_windows_of_several_times_per_call_keep_the_runs_checkpoint_times():
    """A run that changes over to the loop at logging time 5 (its loop compiled beside it) with
    windows of 3 intervals from its first: the calls end at the run's window ends (6, 9, ...),
    not at 5 + 3k, so its checkpoints stay where they would have been."""
    from mwmr_torch.engine import simulation as sim

    p = problem()
    times = log_times(2.0, 0.1, [])
    loop = EagerLoop(p, unroll=True, samples=4)
    ends = []
    with torch.no_grad():
        state = p.solver.init(p.learner, 0.0, p.y0)
        p.solver.compile = False
        out = simulate(p.learner, p.solver, state, times[:5], lambda *a: False, lead=2, blowup=1e6)  # eager to 5
        alive, last = torch.ones(1, dtype=torch.bool), out.state.y.clone()
        sim._looped_samples(p.learner, loop, out, times, 5, (lambda *a: False, lambda i, o: ends.append(i + 1)), alive,
                            last, 1e6, 3, 0)
    assert ends == [6, 9, 12, 15, 18, 20] and out.state.t == times[-1]


def test_a_non_finite_stage_of_a_rejected_step_does_not_leak():
    p = problem()
    names, tensors = rhs_tensors(p.learner)
    lp = SteppingLoop(p.learner, p.solver.tableau, names, 2, p.solver.controller)
    y = p.y0.clone()
    K = torch.full((7, *y.shape), math.nan, dtype=y.dtype)  # scratch stages holding NaN: 0 × NaN = NaN
    K[0] = p.learner(0.0, y)
    col = torch.zeros(1, 1, dtype=y.dtype)
    t, h, y1, K1, s, rej, counts, flags, it = lp(
        tensors, col, col + 1e-3, y, K, torch.tensor(1), torch.zeros(1, 1, dtype=torch.bool),
        torch.zeros(1, 2, dtype=torch.long), col + 0.1, torch.tensor((1e-6, 1e-8, 1e-10, 1e6), dtype=y.dtype))
    # the poisoned trial is rejected, its stages cleared, and the loop then lands normally
    assert int(flags[0]) == LANDED and float(t) == pytest.approx(0.1)
    assert int(counts[0, 1]) >= 1 and bool(torch.isfinite(y1).all()) and bool(torch.isfinite(K1).all())


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    d = tmp_path_factory.mktemp("mwmr_cache")
    mp = pytest.MonkeyPatch()
    mp.setenv("MWMR_TORCH_CACHE", str(d))
    yield d
    mp.undo()


def test_the_compiled_loop_equals_the_eager_engine_and_is_cached_per_structure(cache):
    p = problem()
    compiled = loop_for(p.solver, p.learner, p.y0, p.learner.slices["xr"].stop, 100.0)
    assert compiled is not None and compiled.compiled_now and compiled.path.parent == cache / "loops"
    looped = run(p, 3.0, compiled=compiled)
    eager = run(problem(), 3.0)
    assert looped.state.stats.as_dict() == eager.state.stats.as_dict()
    torch.testing.assert_close(looped.state.y, eager.state.y, rtol=1e-11, atol=1e-13)
    # other values of the same structure: the same package, loaded, not compiled
    sets = ["critic.eta_c=3.0", "actor.eta_a1=2.0", "plant.x0=[0.5, -1.0]", "probing.scale=0.5", "solver.rtol=1e-7"]
    q = problem(*sets)
    again = loop_for(q.solver, q.learner, q.y0, q.learner.slices["xr"].stop, 1.0)  # auto, short, but cached
    assert again is not None and not again.compiled_now and again.path == compiled.path and again.seconds < 1.0
    looped = run(q, 3.0, compiled=again)
    eager = run(problem(*sets), 3.0)
    assert looped.state.stats.as_dict() == eager.state.stats.as_dict()
    torch.testing.assert_close(looped.state.y, eager.state.y, rtol=1e-11, atol=1e-13)
    # a structural change (another basis) is another package
    r = problem("basis.degrees=[2, 4]", "critic.W0=0.5", "actor.W0=0.5")
    assert loop_for(r.solver, r.learner, r.y0, r.learner.slices["xr"].stop, 1.0) is None  # auto: short, not cached
    # cached: the package where it is there; else eager, whatever the run's length, and nothing compiled
    c = problem("solver.compile=cached", *sets)
    found = loop_for(c.solver, c.learner, c.y0, c.learner.slices["xr"].stop, 100.0)
    assert found is not None and not found.compiled_now and found.path == compiled.path
    before = sorted((cache / "loops").iterdir())
    r = problem("basis.degrees=[2, 4]", "critic.W0=0.5", "actor.W0=0.5", "solver.compile=cached")
    assert loop_for(r.solver, r.learner, r.y0, r.learner.slices["xr"].stop, 500.0, background=True) is None
    assert loop_report(r.solver, r.learner)["loop_reason"] == \
        "solver.compile is cached and no compiled loop of this structure is cached"
    assert sorted((cache / "loops").iterdir()) == before and not r.solver.__dict__.get("_pending")


def test_a_structure_new_only_by_its_sources_reuses_the_package_of_its_program(cache, monkeypatch, tmp_path):
    """A fresh cache (so a new structure, as after an edit of any source file) exports the loop,
    finds its program kept and loads that package, compiling nothing; a kept package that does
    not load is forgotten, with no note against the structure (the next try compiles)."""
    from mwmr_torch.solvers.compiled import program_cache

    p = problem()
    lead = p.learner.slices["xr"].stop
    compiled = loop_for(p.solver, p.learner, p.y0, lead, 100.0)  # cached by the test above (or compiled now)
    key, _ = compile_build.program_of(compiled.path)
    monkeypatch.setenv("MWMR_TORCH_PROGRAM_CACHE", str(tmp_path / "programs"))
    program_cache.keep(key, compiled.path)

    def no_compiler(*a, **k):
        raise RuntimeError("compiled again")

    monkeypatch.setattr(torch._inductor, "aoti_compile_and_package", no_compiler)
    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path / "fresh"))
    q = problem("critic.eta_c=3.0")
    again = loop_for(q.solver, q.learner, q.y0, lead, 100.0)
    assert again is not None and again.compiled_now and again.path.parent == tmp_path / "fresh" / "loops"
    assert compile_build.program_of(again.path) == (key, True)
    report = loop_report(q.solver, q.learner)
    assert report["loop_program"] == key and report["loop_program_reused"] and report["loop_compile_seconds"] > 0
    looped, eager = run(q, 3.0, compiled=again), run(problem("critic.eta_c=3.0"), 3.0)
    assert looped.state.stats.as_dict() == eager.state.stats.as_dict()
    torch.testing.assert_close(looped.state.y, eager.state.y, rtol=1e-11, atol=1e-13)
    # a kept package damaged (replaced, as packages always are): it fails to load, is forgotten, nothing noted
    (tmp_path / "junk").write_bytes(b"not a package")
    (tmp_path / "junk").replace(tmp_path / "programs" / f"{key}.pt2")
    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path / "third"))
    r = problem()
    with pytest.warns(RuntimeWarning, match="compiling the stepping loop failed"):
        assert loop_for(r.solver, r.learner, r.y0, lead, 100.0) is None
    assert not (tmp_path / "programs" / f"{key}.pt2").exists()
    assert not list((tmp_path / "third" / "loops").glob("*.failed")) and not list((tmp_path / "third" / "loops").glob("*.pt2"))


def test_a_failing_compiler_warns_and_the_run_steps_eagerly(cache, monkeypatch):
    def broken(*a, **k):
        raise RuntimeError("no C++ compiler here")

    monkeypatch.setattr(torch.export, "export", broken)
    p = problem("solver.compile=true", "solver.method=rk4", "solver.dt=0.01")  # not cached
    with pytest.warns(RuntimeWarning, match="compiling the stepping loop failed.*stepping eagerly"):
        assert loop_for(p.solver, p.learner, p.y0, p.learner.slices["xr"].stop, 1.0) is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # asked again: no second try, no second warning
        assert loop_for(p.solver, p.learner, p.y0, p.learner.slices["xr"].stop, 1.0) is None


def test_compile_settings_are_checked():
    from mwmr_torch.core.config import ConfigError

    with pytest.raises(ConfigError, match="solver.compile.*true, false, auto or cached"):
        load(CONFIGS / "vl2010_nonlinear.yaml", ["solver.compile=sometimes"])
    assert load(CONFIGS / "vl2010_nonlinear.yaml")["solver"]["compile"] == "auto"
    p = problem("solver.compile=false")
    assert loop_for(p.solver, p.learner, p.y0, 2, 100.0) is None


@pytest.mark.slow  # a compile of ~40 s: the slow suite's (tests/test_traced_basis.py's per-member case compiles too)
def test_a_per_member_batch_through_the_compiled_loop_takes_each_members_eager_steps(cache):
    """Three members (different critic gains and starts) through one compiled loop for any
    row count: each takes the steps it takes eagerly, down to the last one stepping alone."""
    cfgs = [load(CONFIGS / "vl2010_nonlinear.yaml", [f"critic.eta_c={g}", f"plant.x0=[{x}, 1.0]"])
            for g, x in ((10.0, 1.0), (3.0, -0.5), (30.0, 2.0))]

    def batch(compile):
        p = build([dict(c, solver=dict(c["solver"], compile=compile)) for c in cfgs])
        with torch.no_grad():
            state = p.solver.init(p.learner, 0.0, p.y0)
            return simulate(p.learner, p.solver, state, log_times(3.0, 0.1, []), lambda *a: False,
                            lead=p.learner.slices["xr"].stop, blowup=1e6)

    eager, looped = batch(False), batch(True)
    assert any(p.name.startswith("dopri5-rows-") for p in (cache / "loops").iterdir())
    assert torch.equal(looped.state.member_nfev, eager.state.member_nfev)
    assert len(set(eager.state.member_nfev.tolist())) == 3  # the members do differ
    torch.testing.assert_close(looped.state.y, eager.state.y, rtol=1e-11, atol=1e-13)


def test_a_structure_that_fails_to_compile_is_noted_and_not_retried(cache, monkeypatch, tmp_path):
    calls = tmp_path / "calls"  # the compile runs in a child process: it counts in a file

    def unsupported(*a, **k):
        with open(calls, "a") as fh:
            fh.write("1")
        raise NotImplementedError("autograd.grad inside a while_loop")

    monkeypatch.setattr(torch.export, "export", unsupported)
    p = problem("solver.method=euler", "solver.dt=0.01")  # not cached
    with pytest.warns(RuntimeWarning, match="compiling the stepping loop failed"):
        assert loop_for(p.solver, p.learner, p.y0, p.learner.slices["xr"].stop, 100.0) is None
    (note,) = (cache / "loops").glob("euler-*.failed")
    assert "autograd.grad inside a while_loop" in note.read_text()
    q = problem("solver.method=euler", "solver.dt=0.01")  # a later run that auto would compile: told why
    with pytest.warns(RuntimeWarning, match="did not compile before.*autograd.grad"):
        assert loop_for(q.solver, q.learner, q.y0, q.learner.slices["xr"].stop, 100.0) is None
    assert loop_report(q.solver, q.learner) == {"loop": "eager", "loop_body": None, "loop_reason":
                                                "this structure did not compile before (NotImplementedError: "
                                                "autograd.grad inside a while_loop)"}
    s = problem("solver.method=euler", "solver.dt=0.01")  # a short run under auto: not asked, not told
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert loop_for(s.solver, s.learner, s.y0, s.learner.slices["xr"].stop, 1.0) is None
    assert "short" in loop_report(s.solver, s.learner)["loop_reason"]
    r = problem("solver.method=euler", "solver.dt=0.01", "solver.compile=true")  # asked for: told why
    with pytest.warns(RuntimeWarning, match="did not compile before.*autograd.grad"):
        assert loop_for(r.solver, r.learner, r.y0, r.learner.slices["xr"].stop, 1.0) is None
    assert calls.read_text() == "1"


@pytest.mark.slow  # two compiles, one stopped by its budget: the slow suite's
def test_a_compile_past_its_budget_is_stopped_noted_and_retried_with_a_larger_one(monkeypatch, tmp_path):
    cache = tmp_path / "cache"  # its own: the tests above leave notes for these structures
    monkeypatch.setenv("MWMR_TORCH_CACHE", str(cache))

    def hangs(*a, **k):
        (tmp_path / "started").write_text("")
        time.sleep(60)

    monkeypatch.setattr(torch.export, "export", hangs)
    p = problem("solver.method=euler", "solver.dt=0.02", "solver.compile=true", "solver.compile_budget=2")
    t0 = time.perf_counter()
    with pytest.warns(RuntimeWarning, match=r"did not compile within 2 s \(solver.compile_budget\)"):
        assert loop_for(p.solver, p.learner, p.y0, p.learner.slices["xr"].stop, 1.0) is None
    assert time.perf_counter() - t0 < 20 and (tmp_path / "started").exists()
    (note,) = (cache / "loops").glob("euler-*.failed")
    assert note.read_text().startswith("did not compile within 2 s")
    assert not list((cache / "loops").glob("*.tmp.pt2"))
    q = problem("solver.method=euler", "solver.dt=0.02", "solver.compile=true", "solver.compile_budget=1")
    with pytest.warns(RuntimeWarning, match="did not compile before"):  # a budget no larger: not tried again
        assert loop_for(q.solver, q.learner, q.y0, q.learner.slices["xr"].stop, 1.0) is None
    monkeypatch.undo()
    monkeypatch.setenv("MWMR_TORCH_CACHE", str(cache))
    r = problem("solver.method=euler", "solver.dt=0.02", "solver.compile=true", "solver.compile_budget=600")
    compiled = loop_for(r.solver, r.learner, r.y0, r.learner.slices["xr"].stop, 1.0)  # a larger one: tried, compiles
    assert compiled is not None and not note.exists()
    report = loop_report(r.solver, r.learner)
    assert report["loop_compile_seconds"] == compiled.seconds > 0
    assert {k: report[k] for k in ("loop", "loop_reason", "loop_body")} == {"loop": "compiled", "loop_reason": None,
                                                                          "loop_body": "stage"}


def test_the_whole_step_body_compiled_equals_the_eager_engine_and_auto_prefers_it_once_cached(cache):
    p = problem("solver.loop=step")
    lead = p.learner.slices["xr"].stop
    compiled = loop_for(p.solver, p.learner, p.y0, lead, 100.0)
    assert compiled is not None and compiled.loop.unroll and compiled.compiled_now
    looped, eager = run(p, 3.0, compiled=compiled), run(problem(), 3.0)
    assert looped.state.stats.as_dict() == eager.state.stats.as_dict()
    torch.testing.assert_close(looped.state.y, eager.state.y, rtol=1e-11, atol=1e-13)
    q = problem("critic.eta_c=3.0")  # auto and short, with the whole step cached: that one
    again = loop_for(q.solver, q.learner, q.y0, lead, 1.0)
    assert again is not None and again.path == compiled.path and not again.compiled_now
    r = problem("solver.loop=stage")
    staged = loop_for(r.solver, r.learner, r.y0, lead, 100.0)
    assert staged is not None and not staged.loop.unroll and staged.path != compiled.path


@pytest.mark.parametrize("sets,duration,asked", [
    ([], 300.0, [(True, False), (False, False), (True, True), (False, True)]),  # big: the whole step (stage if it fails)
    ([], 50.0, [(True, False), (False, False), (False, True)]),                 # mid-sized: the stage body
    ([], 10.0, [(True, False), (False, False)]),                                # small: only what is cached
    (["solver.loop=stage"], 300.0, [(False, True)]),
    (["solver.loop=step"], 10.0, [(True, False)]),
])
def test_auto_picks_the_loop_body_by_the_runs_size(monkeypatch, sets, duration, asked):
    seen = []
    monkeypatch.setattr(policy, "compiled_loop", lambda f, loop, y, settings, build, members, quiet, budget,
                        evaluation: seen.append((loop.unroll, build)))
    p = problem(*sets)
    assert loop_for(p.solver, p.learner, p.y0, 2, duration) is None
    assert seen == asked


def test_the_solvers_memory_answers_only_the_kind_of_loop_asked_for(monkeypatch):
    """One right-hand side asked for its evaluating whole step, then for the plain one (and
    back): each ask gets a loop of its own kind, not the one remembered from the other."""
    built = []

    def stand_in(f, loop, y, settings, build, members, quiet, budget, evaluation):
        built.append(loop.evaluates is not None)
        return types.SimpleNamespace(loop=loop, compiled_now=True, seconds=0.0)
    monkeypatch.setattr(policy, "compiled_loop", stand_in)
    p = problem("solver.loop=step", "solver.compile=true")
    lead = p.learner.slices["xr"].stop
    first = loop_for(p.solver, p.learner, p.y0, lead, 1.0, evaluates=True)
    assert first.loop.evaluates is not None and "dy" in first.loop.evaluates
    assert loop_for(p.solver, p.learner, p.y0, lead, 1.0, evaluates=True) is first  # remembered
    plain = loop_for(p.solver, p.learner, p.y0, lead, 1.0)
    assert plain is not first and plain.loop.evaluates is None
    assert loop_for(p.solver, p.learner, p.y0, lead, 1.0) is plain
    assert built == [True, False]
    assert loop_for(p.solver, p.learner, p.y0, lead, 1.0, evaluates=True).loop.evaluates is not None


def test_the_loop_setting_is_checked():
    from mwmr_torch.core.config import ConfigError

    with pytest.raises(ConfigError, match="solver.loop"):
        load(CONFIGS / "vl2010_nonlinear.yaml", ["solver.loop=sometimes"])
    assert load(CONFIGS / "vl2010_nonlinear.yaml")["solver"]["loop"] == "auto"


@pytest.mark.slow  # two more compiles; dopri5's stage and step bodies are compiled in the default suite
@pytest.mark.parametrize("method,body", [("rk4", "stage"), ("euler", "step")])
def test_the_fixed_step_methods_compile_and_equal_the_eager_engine(tmp_path, monkeypatch, method, body):
    """(Their step is carried unchanged: an input returned as an output stopped the export.) A
    cache of its own: the failing-compiler test above leaves a note for the rk4 structure."""
    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path))
    sets = [f"solver.method={method}", "solver.dt=0.01", f"solver.loop={body}"]
    p = problem(*sets, "solver.compile=true")
    compiled = loop_for(p.solver, p.learner, p.y0, p.learner.slices["xr"].stop, 3.0)
    assert compiled is not None and compiled.loop.unroll == (body == "step")
    looped, eager = run(p, 3.0, compiled=compiled), run(problem(*sets), 3.0)
    assert looped.state.stats.as_dict() == eager.state.stats.as_dict()
    torch.testing.assert_close(looped.state.y, eager.state.y, rtol=1e-11, atol=1e-13)


@pytest.mark.slow  # two compiles of a minute each: the slow suite's (the default suite stays within minutes)
@pytest.mark.parametrize("body", ["step", "stage"])
def test_samples_that_change_the_right_hand_side_are_one_compiled_evaluation_each(cache, tmp_path, body):
    """Redrawn extrapolation points change the right-hand side at every sample: the sample and
    the derivative to go on from are one evaluation, equal to the eager run's — the whole step
    evaluates each call's start itself (no package of its own for the samples), the stage body
    takes them from one call of the compiled evaluation."""
    import json

    import numpy as np

    from mwmr_torch.apps.train import train

    sets = ["critic.extrapolation.resample=true", "critic.extrapolation.points=8", "duration=2", f"solver.loop={body}"]
    runs, before = {}, set(cache.glob("loops/*.pt2"))
    for mode in ("true", "false"):
        cfg = load(CONFIGS / "vl2010_nonlinear_extrapolation.yaml", sets + [f"solver.compile={mode}"])
        run_dir = train(cfg, tmp_path / mode, progress=False)
        runs[mode] = (json.loads((run_dir / "summary.json").read_text()), np.load(run_dir / "trajectory.npz"))
    (compiled, a), (eager, b) = runs["true"], runs["false"]
    assert compiled["loop"] == "compiled" and compiled["loop_body"] == body and compiled["loop_reason"] is None
    assert eager["loop"] == "eager" and eager["loop_reason"] == "solver.compile is false"
    added = {p.name for p in set(cache.glob("loops/*.pt2")) - before}
    assert any(n.startswith("dopri5-evaluating-") for n in added) == (body == "step")
    assert any(n.endswith("-evaluate.pt2") for n in added) == (body == "stage")
    assert (compiled["nfev"], compiled["n_accepted"]) == (eager["nfev"], eager["n_accepted"])
    for key in ("x", "Wc", "Wa", "delta", "delta_points_rms", "u"):
        np.testing.assert_allclose(a[key], b[key], rtol=1e-9, atol=1e-12, err_msg=key)


def test_several_packages_compile_side_by_side_each_with_its_own_result(tmp_path):
    """The loop and the samples' evaluation compile in two children at once: here each build
    waits for a file the other writes, which only finishes side by side; a failing build is
    reported in its place; past the budget every child is stopped."""
    a, b = tmp_path / "a", tmp_path / "b"

    def meet(mine, theirs):
        def build():
            mine.write_text("")
            for _ in range(400):
                if theirs.exists():
                    return
                time.sleep(0.05)
            raise TimeoutError("alone")
        return build

    def fails():
        raise NotImplementedError("no export for this")
    assert compile_build.compile_all([meet(a, b), meet(b, a), fails], 60.0) == [
        (None, False), (None, False), ("NotImplementedError: no export for this", False)]
    t0 = time.perf_counter()
    got = compile_build.compile_all([lambda: time.sleep(60), lambda: time.sleep(60)], 1.0)
    assert got == [("did not compile within 1 s (solver.compile_budget); stopped", False)] * 2
    assert time.perf_counter() - t0 < 20


def test_a_compiling_process_that_dies_is_tried_again_once_then_noted(tmp_path):
    """A child killed by a signal (here SIGKILL, as from the OOM killer; forks of a process with a
    half-started Ray died of SIGSEGV in CI) is said in words and noted in ``.died``: the next try
    compiles; a second death stands in ``.failed``."""
    import os
    import signal

    from mwmr_torch.solvers.compiled.cache import note_failure, standing_failure

    (why, transient), = compile_build.compile_all([lambda: os.kill(os.getpid(), signal.SIGKILL)], 60.0)
    assert (why, transient) == ("the compiling process died (killed by SIGKILL)", False)
    path = tmp_path / "loop.pt2"
    note_failure(path, why, transient)
    assert standing_failure(path, 60.0) is None and path.with_suffix(".died").read_text().strip() == why
    compile_build._note_program(path, "key", False)  # a later success clears the first death
    assert not path.with_suffix(".died").exists()
    note_failure(path, why, transient)
    assert standing_failure(path, 60.0) is None
    note_failure(path, why, transient)
    assert standing_failure(path, 60.0) == why + "; it died before too"
    assert not path.with_suffix(".died").exists()
    note_failure(path, "NotImplementedError: no export for this", False)  # any other cause stands at once
    assert standing_failure(path, 60.0) == "NotImplementedError: no export for this"


def test_a_samples_evaluation_that_fails_to_compile_is_warned_noted_and_not_retried(cache, monkeypatch, tmp_path):
    """(The loop stands in: only the evaluation's package is built here.)"""
    import types

    calls = tmp_path / "calls"

    def unsupported(*a, **k):
        with open(calls, "a") as fh:
            fh.write("1")
        raise NotImplementedError("data-dependent control flow")

    monkeypatch.setattr(compile_build, "_package", unsupported)
    (cache / "loops").mkdir(exist_ok=True)  # where the stand-in loop's package would be

    def solver_with_a_loop():
        q = problem()
        fake = types.SimpleNamespace(path=cache / "loops" / "stand-in.pt2", loop=types.SimpleNamespace(
            names=rhs_tensors(q.learner)[0], evaluates=None))  # a loop that takes f(t, y) in
        q.solver.__dict__["_loops"] = {(id(q.learner), False): (q.learner, fake, None)}
        return q
    q = solver_with_a_loop()
    with pytest.warns(RuntimeWarning, match="compiling the samples' evaluation failed.*data-dependent"):
        assert loop_mod.evaluation_for(q.solver, q.learner, q.y0) is None
    note = cache / "loops" / "stand-in-evaluate.failed"
    assert "data-dependent control flow" in note.read_text()
    assert loop_mod.evaluation_for(q.solver, q.learner, q.y0) is None   # remembered: no second try
    r = solver_with_a_loop()  # a later run: the note answers, no compile, no second warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert loop_mod.evaluation_for(r.solver, r.learner, r.y0) is None
    assert calls.read_text() == "1"


def test_the_cli_says_once_why_a_run_steps_eagerly_and_the_summary_records_it(monkeypatch, tmp_path):
    """A compile that fails: its notice shows even with --no-progress, the reason comes once as a
    warning (the CLI prints warnings as one line each), the run completes eagerly and
    summary.json says why."""
    import json

    from conftest import cli

    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path / "cache"))

    def broken(*a, **k):
        raise RuntimeError("no exporter here")

    monkeypatch.setattr(torch.export, "export", broken)  # the compile's child process inherits it
    with pytest.warns(RuntimeWarning) as seen:
        r = cli("train", CONFIGS / "vl2010_nonlinear.yaml", "--set", "duration=0.5", "--set", "solver.compile=true",
                "--set", "solver.method=rk4", "--set", "solver.dt=0.01", "--out", tmp_path / "runs", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "mwmr-torch: compiling the stepping loop" in r.stderr
    why = "compiling the stepping loop failed (RuntimeError: no exporter here)"
    assert [str(w.message) for w in seen if "stepping loop" in str(w.message)] == [why + "; stepping eagerly"]
    (run,) = (tmp_path / "runs").iterdir()
    summary = json.loads((run / "summary.json").read_text())
    assert (summary["loop"], summary["loop_body"], summary["loop_reason"]) == ("eager", None, why)


def test_the_whole_step_loop_refuses_a_state_without_its_derivative():
    """A whole-step loop takes K[0] as f(t, y): started without it (a sample changed the
    right-hand side) it would step from zeros, so it says what is missing instead; the engine
    hands it the compiled evaluation's f first (``_looped``)."""
    from mwmr_torch import Dopri5
    from mwmr_torch.solvers.base import SolverState
    from mwmr_torch.solvers.compiled import CompiledLoop, SteppingLoop

    class Decay(torch.nn.Module):
        def forward(self, t, y):
            return -y

    f, solver = Decay(), Dopri5()
    y = torch.ones(1, 2, dtype=torch.float64)
    for unroll, restarts in ((True, False), (False, True)):
        assert SteppingLoop(f, solver.tableau, [], 2, solver.controller, unroll=unroll).restarts is restarts
    loop = CompiledLoop(None, SteppingLoop(f, solver.tableau, [], 2, solver.controller, unroll=True),
                        (1e-6, 1e-8, 1e-12), Path("unused.pt2"), False, 0.0)
    with pytest.raises(ValueError, match="evaluate state.f first"):
        loop.advance(f, SolverState(t=0.0, y=y, dt=0.1, f=None), 1.0, 1e6)


def _key(*sets, config="vrabie2009.yaml"):
    p = problem(*sets, config=config)
    lp = SteppingLoop(p.learner, p.solver.tableau, rhs_tensors(p.learner)[0], p.learner.slices["xr"].stop,
                      p.solver.controller)
    return loop_mod.structure_parts(p.learner, lp, p.y0), loop_mod.structure_key(p.learner, lp, p.y0)


def test_gains_and_the_number_of_extrapolation_points_are_inputs_not_structure():
    parts, key = _key()
    for sets in (["critic.extrapolation.eta_c2=20"], ["critic.extrapolation.points=17"],
                 ["critic.extrapolation.forgetting=0.1"], ["critic.eta_c=3", "actor.eta_a1=2", "critic.beta=0.5"],
                 ["critic.extrapolation.box=0.5"]):
        assert _key(*sets)[1] == key, sets
    assert "tensor extrapolation.unit" in parts  # its K a label: ('points', 2)
    assert _key("basis.degrees=[2, 4]", "critic.W0=0.5", "actor.W0=0.5")[1] != key
    assert _key("critic.extrapolation.points=1")[1] != key  # one point: a constant size to the exporter


def test_a_new_structure_is_told_by_what_differs_from_the_nearest_cached_one(tmp_path):
    import json

    parts, key = _key()
    (tmp_path / f"dopri5-{key}.parts.json").write_text(json.dumps(parts))
    other, _ = _key("basis.degrees=[2, 4]", "critic.W0=0.5", "actor.W0=0.5")
    said = loop_mod.what_is_new(other, tmp_path, "dopri5-")
    assert "module critic.basis (PolynomialBasis)" in said and said.endswith(" more changed")  # other terms
    assert "\n" not in said
    assert loop_mod.what_is_new(other, tmp_path, "dopri5-rows-") is None  # another kind: none to compare
    assert loop_mod.what_is_new(parts, tmp_path, "dopri5-") == "nothing (the cached package was removed)"


@pytest.mark.slow  # a compile of ~50 s: the slow suite's
def test_a_compiled_loop_interpolating_several_samples_per_call_takes_the_eager_dense_steps(cache):
    """solver.dense_output through the whole step compiled: the samples interpolated inside the
    loop, several per call (VL2010: up to 16 a step, 32 a call), equal the eager dense engine's
    (the same steps and counts; the samples and the state to rounding), and it lands where the
    run must (the probing switch-off, the checkpoint grid, the end)."""
    from mwmr_torch.engine.simulation import landing_times

    sets = ("solver.loop=step", "solver.dense_output=true")
    p = problem(*sets)
    lead = p.learner.slices["xr"].stop
    compiled = loop_for(p.solver, p.learner, p.y0, lead, 100.0, dense=True)
    assert compiled is not None and compiled.loop.dense and compiled.loop.per_step == 16 and compiled.loop.samples == 32
    times = log_times(20.0, 0.1, [])
    lands = landing_times(times, [7.0], every=5.0)

    def sampled(q, loop):
        rows, ends = [], []
        with torch.no_grad():
            state = q.solver.init(q.learner, 0.0, q.y0)
            if loop is None:
                q.solver.compile = False
            else:
                q.solver.__dict__["_loops"] = {(id(q.learner), False): (q.learner, loop, None, (True, False))}
            out = simulate(q.learner, q.solver, state, times, lambda i, t, y, a: rows.append(y.clone()) or False,
                           lead=lead, blowup=1e6, lands=lands, after_sample=lambda i, o: ends.append(times[i]))
        return torch.stack(rows), out, ends
    calls, package = [], compiled.run
    compiled.run = lambda *a: calls.append(1) or package(*a)
    looped, l_out, l_ends = sampled(p, compiled)
    eager, e_out, e_ends = sampled(problem(*sets), None)
    assert l_out.state.stats.as_dict() == e_out.state.stats.as_dict()
    assert len(calls) <= 12  # 200 logging times: a call per 16-32 of them and per landing (5)
    torch.testing.assert_close(looped, eager, rtol=1e-11, atol=1e-13)
    torch.testing.assert_close(l_out.state.y, e_out.state.y, rtol=1e-11, atol=1e-13)
    assert set(lands) <= set(l_ends)


@pytest.mark.parametrize("dense,unroll,samples", [(False, False, 0), (False, True, 0), (False, True, 4),
                                                  (True, True, 4), (True, False, 0)])
def test_the_exports_dynamic_shapes_group_the_loops_trailing_inputs_as_its_signature_does(dense, unroll, samples):
    """A problem whose tensors have a dynamic size (the extrapolation points): one entry per
    named input of the loop and one tuple for its ``*dense`` inputs (samples, dense output),
    as torch.export matches them — flat, a whole-step loop landing on several samples per
    call failed to export ("`inputs` has 11 elements, but `dynamic_shapes` has 13")."""
    import inspect

    from mwmr_torch.solvers.compiled.program import example_args, rows_dynamic

    p = problem(config="vl2010_nonlinear_extrapolation.yaml")
    names = rhs_tensors(p.learner)[0]
    lp = SteppingLoop(p.learner, p.solver.tableau, names, 2, p.solver.controller, unroll=unroll, dense=dense,
                      samples=samples, per_step=2 if dense and samples else 0)
    args = example_args(p.learner, lp, p.y0)
    named = len(inspect.signature(lp.forward).parameters) - 1  # all but *dense
    for members in (None, list(p.learner.member_tensors())):
        shapes = rows_dynamic(p.learner, members, dense, unroll, samples if members is None else 0)
        extra = len(args) - named if members is None else (4 + unroll if dense else 0)
        assert shapes is not None and len(shapes) == named + bool(extra)
        assert shapes[0] is not None and any(d for d in shapes[0] if d)  # the points: dynamic
        if extra:
            assert isinstance(shapes[-1], tuple) and len(shapes[-1]) == extra


@pytest.mark.slow  # an export of the whole step (~10 s), no compile
def test_a_whole_step_loop_of_several_samples_per_call_exports_with_dynamic_points():
    from mwmr_torch.bases import traced
    from mwmr_torch.solvers.compiled.program import example_args, rows_dynamic

    p = problem(config="vl2010_nonlinear_extrapolation.yaml")
    lp = SteppingLoop(p.learner, p.solver.tableau, rhs_tensors(p.learner)[0], 2, p.solver.controller, unroll=True,
                      samples=4)
    with torch.no_grad(), traced.prepared(p.learner, p.y0.dtype, p.y0.device):
        exported = torch.export.export(lp, example_args(p.learner, lp, p.y0), strict=True,
                                       dynamic_shapes=rows_dynamic(p.learner, None, False, True, 4))
    assert exported.range_constraints  # the points: a symbol, not a constant


def test_runs_that_differ_only_in_their_seed_share_their_compiled_loop():
    """The extrapolation points are drawn outside the right-hand side (into buffers), so the
    seed is not structure (a bench's seeds of one cell: one compile, not one each); the
    problem's other attributes still are."""
    from mwmr_torch.solvers.compiled.cache import key_of, structure_parts

    def key(*sets):
        p = problem(*sets, config="vl2010_nonlinear_extrapolation.yaml")
        loop = SteppingLoop(p.learner, p.solver.tableau, rhs_tensors(p.learner)[0], 2, p.solver.controller)
        return key_of(structure_parts(p.learner, loop, p.y0))

    assert key("seed=0") == key("seed=7") != key("seed=0", "critic.extrapolation.sampler=grid",
                                               "critic.extrapolation.points=25")


def test_the_sources_in_a_structure_key_are_those_the_process_runs(tmp_path):
    """The package's sources are hashed once per process: an edit made while a process runs
    (a compile beside a run, a bench's compiles) does not change its keys, which name the code
    it runs; a process started after the edit gets another key."""
    from mwmr_torch.solvers.compiled.cache import package_sources

    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.py").write_text("y = 2\n")
    before = package_sources(tmp_path)
    (tmp_path / "sub" / "b.py").write_text("y = 3\n")
    assert package_sources(tmp_path) == before
    package_sources.cache_clear()  # as a new process
    assert package_sources(tmp_path) != before
