"""Samples from dense output (mwmr_torch/solvers/dense.py and every engine path): dopri5's
continuous extension is its 4th-order interpolant (exact for quartic solutions, the step's
ends reproduced), samples taken from it agree with landed samples and analytic solutions to
the tolerance, cost fewer evaluations, and every path (the eager step, the compiled loop's two
bodies, per-member stepping eager and through the loop) gives the same samples; breaks and the
end are landed, and samples that change the right-hand side always land."""
from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from mwmr_torch import Dopri5
from mwmr_torch.engine.simulation import landing_times, log_times, loop_evaluates, simulate
from mwmr_torch.solvers import compiled as loop_mod
from mwmr_torch.solvers.compiled import SteppingLoop, member_step, rhs_tensors
from mwmr_torch.solvers.dense import DOPRI5_DENSE, DenseStep, KeptSamples
from mwmr_torch.solvers.dopri5 import _B5


class Decay(torch.nn.Module):
    """dy/dt = −λ_b y (one rate per member, selectable by rows) plus a forcing cos(t)."""

    def __init__(self, lam):
        super().__init__()
        self.register_buffer("lam", torch.as_tensor(lam, dtype=torch.float64))

    def forward(self, t, y):
        return -self.lam.reshape(-1, 1) * y + torch.cos(torch.as_tensor(t, dtype=y.dtype))

    def member_tensors(self):
        return {"lam": self.lam}


def exact(lam: float, y0: torch.Tensor, t: float) -> torch.Tensor:
    """y' = −λy + cos t: y = (y0 − λ/(1+λ²)) e^{−λt} + (λ cos t + sin t)/(1 + λ²)."""
    a = lam / (1 + lam * lam)
    return (y0 - a) * math.exp(-lam * t) + (lam * math.cos(t) + math.sin(t)) / (1 + lam * lam)


def test_the_interpolant_is_dopri5s_continuous_extension():
    # at θ = 1 it is the step's 5th-order solution; its weights sum to θ (consistency)
    for j in range(7):
        assert sum(DOPRI5_DENSE[j]) == pytest.approx(_B5[j], abs=1e-15)
    # y' = 4t³ (y = t⁴): the 4th-order interpolant is exact inside a step
    solver = Dopri5(rtol=1e-3, atol=1e-3, dt=0.7)
    f = lambda t, y: torch.full_like(y, 4.0) * torch.as_tensor(t, dtype=y.dtype) ** 3  # noqa: E731
    st = solver.init(f, 0.0, torch.zeros(1, 1, dtype=torch.float64))
    st = solver.step(f, st, 10.0, dense=True)
    t0, h = st.dense.t0, st.dense.h
    assert h > 0.1 and st.t == pytest.approx(t0 + h)
    for theta in (0.0, 0.25, 0.5, 0.9, 1.0):
        t = t0 + theta * h
        assert float(st.dense(t)) == pytest.approx(t ** 4, rel=1e-13, abs=1e-15)
    torch.testing.assert_close(st.dense(st.t), st.y, rtol=1e-15, atol=1e-15)


def test_rows_of_an_interpolant_have_their_own_times():
    y0 = torch.tensor([[1.0], [2.0]], dtype=torch.float64)
    K = torch.ones(7, 2, 1, dtype=torch.float64)  # k ≡ 1: y = y0 + (t − t0)
    step = DenseStep(torch.tensor([[0.0], [1.0]], dtype=torch.float64), torch.tensor([[0.5], [2.0]], dtype=torch.float64), y0, K)
    got = step(torch.tensor([[0.25], [2.0]], dtype=torch.float64))
    torch.testing.assert_close(got, torch.tensor([[1.25], [3.0]], dtype=torch.float64))
    torch.testing.assert_close(step.rows(torch.tensor([1]))(torch.tensor([[3.0]], dtype=torch.float64)),
                               torch.tensor([[4.0]], dtype=torch.float64))


def dopri5(**kw) -> Dopri5:
    """dopri5 at rtol 1e-6, atol 1e-8 with dense output on (``solver.dense_output: true``)."""
    s = Dopri5(**{"rtol": 1e-6, "atol": 1e-8, **kw})
    s.dense_output = True
    return s


def run(f, y0, times, lands, solver=None, changes_rhs=False, on_sample=None, evaluated=None):
    """Samples ``(T, B, D)``, the outcome and the times each sample's state was a step's end."""
    solver = solver or dopri5(compile=False)
    rows, ends = [], []

    def sample(i, t, y, alive):
        rows.append(y.clone())
        return on_sample(i, t, y) if on_sample else False

    with torch.no_grad():
        st = solver.init(f, 0.0, y0)
        out = simulate(f, solver, st, times, sample, lead=y0.shape[1], blowup=1e6, changes_rhs=changes_rhs,
                       lands=lands, after_sample=lambda i, o: ends.append(times[i]), evaluated=evaluated)
    return torch.stack(rows), out, ends


TIMES = log_times(20.0, 0.05, [7.0])
LANDS = landing_times(TIMES, [7.0])


def test_landing_times_are_the_breaks_the_checkpoint_grid_and_the_end():
    assert LANDS == [7.0, 20.0]
    assert landing_times(TIMES, [7.0], every=5.0) == [5.0, 7.0, 10.0, 15.0, 20.0]
    assert landing_times(log_times(1.0, 0.3, [0.5]), [0.5, 3.0]) == [0.5, 1.0]
    assert landing_times(log_times(1.0, 0.3, []), [], every=0.5) == [0.6, 1.0]  # the first sample at or after


def test_dense_samples_agree_with_landed_samples_and_the_solution_for_fewer_evaluations():
    y0 = torch.tensor([[1.0]], dtype=torch.float64)
    dense, d_out, d_ends = run(Decay([0.2]), y0, TIMES, LANDS)
    landed, l_out, l_ends = run(Decay([0.2]), y0, TIMES, None)
    sol = torch.tensor([exact(0.2, 1.0, t) for t in TIMES], dtype=torch.float64).reshape(-1, 1, 1)
    assert dense.shape == landed.shape == sol.shape
    # dopri5 holds each step's local error to the tolerance (atol + rtol·|y| ≈ 1.2e-6 here) and
    # its interpolant is of the same order: samples within a few tolerances, as SciPy's t_eval
    tol = 1e-8 + 1e-6 * float(sol.abs().max())
    assert float((dense - sol).abs().max()) < 10 * tol
    assert float((landed - sol).abs().max()) < tol  # 0.05-s steps: far inside the tolerance
    # the steps no longer stop at the 400 logging times: 46 steps instead of 400
    assert d_out.state.stats.nfev < 0.2 * l_out.state.stats.nfev
    assert d_ends == l_ends == TIMES  # resumable after every sample (the step past it kept)
    assert d_out.state.t == 20.0 and d_out.samples == [len(TIMES)]


def test_without_dense_output_or_with_samples_that_change_the_rhs_every_sample_lands():
    y0 = torch.tensor([[1.0]], dtype=torch.float64)
    off = Dopri5(rtol=1e-6, atol=1e-8, compile=False)
    assert not off.interpolates  # the default: every sample landed
    _, out, _ = run(Decay([0.2]), y0, TIMES, LANDS, solver=off)
    assert out.state.stats.n_accepted >= len(TIMES)
    _, out, _ = run(Decay([0.2]), y0, TIMES, LANDS, changes_rhs=True)
    assert out.state.stats.n_accepted >= len(TIMES)
    # an interpolated sample that changes the right-hand side is an error, not a silent stale derivative
    with pytest.raises(RuntimeError, match="changes_rhs"):
        run(Decay([0.2]), y0, TIMES, LANDS, on_sample=lambda i, t, y: True)


class EagerLoop(loop_mod.CompiledLoop):
    """The stepping loop's own logic run eagerly (its while loop as a Python loop)."""

    def __init__(self, f, solver, unroll: bool, dense: bool = True, evaluates=None, samples: int = 0, per_step: int = 0):
        names = rhs_tensors(f)[0]
        lp = SteppingLoop(f, solver.tableau, names, 1, solver.controller, unroll=unroll, dense=dense, evaluates=evaluates,
                          samples=samples, per_step=per_step)
        super().__init__(lp, lp, (solver.rtol, solver.atol, solver.min_step), None, False, 0.0)


@pytest.mark.parametrize("unroll", [False, True], ids=["stage", "step"])
def test_the_loop_samples_as_the_eager_step(unroll):
    y0 = torch.tensor([[1.0, -0.5]], dtype=torch.float64)
    times, lands = TIMES[:120], landing_times(TIMES[:120], [2.0, 4.0])
    eager, e_out, e_ends = run(Decay([0.2]), y0, times, lands)
    solver = dopri5()
    f = Decay([0.2])
    solver.__dict__["_loops"] = {(id(f), False): (f, EagerLoop(f, solver, unroll))}
    looped, l_out, l_ends = run(f, y0, times, lands, solver=solver)
    assert l_out.state.stats.as_dict() == e_out.state.stats.as_dict() and l_ends == e_ends == times
    torch.testing.assert_close(looped, eager, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("rate,per_step", [(0.2, 2), (0.2, 6), (3.0, 2)], ids=["wide-steps", "room", "short-steps"])
def test_a_loop_that_interpolates_several_samples_per_call_takes_the_eager_steps(rate, per_step):
    """The whole step interpolating up to ``per_step`` logging times per step, 12 per call: the
    eager dense run's steps (counts equal), its samples to rounding, resumable where it lands.
    A step passing more times is taken eagerly (λ = 0.2: ~9 times a step, most steps), a call
    ends at a window of times or a landing; λ = 3 at a tighter tolerance: short steps, in the loop."""
    y0 = torch.tensor([[1.0, -0.5]], dtype=torch.float64)
    times = TIMES[:130]
    lands = landing_times(times, [2.0, 4.0], every=1.5)
    kw = {"rtol": 1e-10, "atol": 1e-12} if rate > 1 else {}
    eager, e_out, e_ends = run(Decay([rate]), y0, times, lands, solver=dopri5(compile=False, **kw))
    solver, f = dopri5(**kw), Decay([rate])
    loop = EagerLoop(f, solver, True, samples=12, per_step=per_step)
    assert loop.loop.per_step == per_step
    calls = []
    advance = loop.advance_samples
    loop.advance_samples = lambda *a, **k: calls.append(a[2]) or advance(*a, **k)
    solver.__dict__["_loops"] = {(id(f), False): (f, loop)}
    looped, l_out, l_ends = run(f, y0, times, lands, solver=solver)
    assert l_out.state.stats.as_dict() == e_out.state.stats.as_dict()
    assert l_out.state.t == e_out.state.t == times[-1] and l_out.samples == [len(times)]
    torch.testing.assert_close(looped, eager, rtol=1e-13, atol=1e-15)
    assert set(lands) <= set(l_ends) <= set(e_ends)  # every landing resumable
    assert max(len(c) for c in calls) == 12 and all(c[-1] in lands or len(c) == 12 for c in calls)
    if rate > 1:  # steps of ~0.01-0.05 s: no step passes more than two times, every time in the loop
        assert len(calls) < len(times) / 8 and set(l_ends) == set(lands)


@pytest.mark.parametrize("path", ["eager", "stage", "step"])
def test_a_sample_that_hands_back_the_new_derivative_steps_as_one_that_only_says_it_changed(path):
    """A sample that changes the right-hand side may return f(t, y) under the new one (train's
    evaluation of a sample with redrawn points is it): every path steps from it exactly as from
    the derivative it would evaluate itself, and counts it the same (the last one too, which
    the final state keeps: where the sample only says so, nothing evaluates it)."""
    y0 = torch.tensor([[1.0, -0.5]], dtype=torch.float64)
    times = TIMES[:60]
    runs = []
    for hands_back in (False, True):
        f = Decay([0.2])
        solver = dopri5(compile=False)
        if path != "eager":
            solver.compile = True
            solver.__dict__["_loops"] = {(id(f), False): (f, EagerLoop(f, solver, path == "step", dense=False))}

        def redraw(i, t, y):  # noqa: B023 - called within this iteration only
            f.lam.fill_(0.2 + 0.05 * (i % 7))  # noqa: B023 - a new right-hand side from this sample on
            return f(t, y) if hands_back else True  # noqa: B023
        runs.append(run(f, y0, times, None, solver=solver, changes_rhs=True, on_sample=redraw))
    (said, s_out, _), (handed, h_out, _) = runs
    assert h_out.state.stats.as_dict() == {**s_out.state.stats.as_dict(), "nfev": s_out.state.stats.nfev + 1}
    assert s_out.state.f is None and h_out.state.f is not None
    torch.testing.assert_close(handed, said, rtol=1e-14, atol=1e-16)
    torch.testing.assert_close(h_out.state.y, s_out.state.y, rtol=1e-14, atol=1e-16)


@dataclasses.dataclass
class DecayEvaluation:
    dy: torch.Tensor | None
    z: torch.Tensor  # a sample's quantity (here 2y)
    absent: torch.Tensor | None = None


class DecayWithEvaluate(Decay):
    def evaluate(self, t, y):
        return DecayEvaluation(dy=self(t, y), z=2 * y)


def test_a_loop_that_evaluates_its_calls_start_hands_each_sample_its_quantities():
    """simulate's ``evaluated``: the whole step evaluating ``f.evaluate`` at every call's start
    (its first stage) steps exactly as the eager engine with each sample's derivative handed
    back, and hands over the evaluation at every sample's time but the last (the loop's next
    call starts there), the start state's first."""
    y0 = torch.tensor([[1.0, -0.5]], dtype=torch.float64)
    times = TIMES[:60]
    runs, got = [], []
    for path in ("eager", "loop"):
        f = DecayWithEvaluate([0.2])
        solver = dopri5(compile=False)
        if path == "loop":
            solver.compile = True
            fields = loop_mod.evaluation_fields(f, y0)
            assert fields == (DecayEvaluation, ("dy", "z"))
            solver.__dict__["_loops"] = {(id(f), False): (f, EagerLoop(f, solver, True, dense=False, evaluates=fields))}
            assert loop_evaluates(f, solver, y0, times, lead=2)

        def redraw(i, t, y, f=f, path=path):
            f.lam.fill_(0.2 + 0.05 * (i % 7))
            return f(t, y) if path == "eager" else True
        runs.append(run(f, y0, times, None, solver=solver, changes_rhs=True, on_sample=redraw,
                        evaluated=(lambda t, ev: got.append((t, ev))) if path == "loop" else None))
    (eager, e_out, _), (looped, l_out, _) = runs
    torch.testing.assert_close(looped, eager, rtol=1e-14, atol=1e-16)
    # the same count: the loop evaluates its first call's start again (the solver's init did) and
    # nothing after the last sample (where one handed back is counted)
    assert l_out.state.stats.as_dict() == e_out.state.stats.as_dict()
    assert [t for t, _ in got] == [0.0, *times[:-1]]
    for (_, ev), y in zip(got, [y0, *looped[:-1]]):
        assert ev.dy is None and ev.absent is None
        torch.testing.assert_close(ev.z, 2 * y, rtol=1e-15, atol=0)
    assert not loop_evaluates(Decay([0.2]), dopri5(compile=False), y0, times, lead=2)  # nothing compiled: no


@pytest.mark.parametrize("through", ["eager", "loop"])
def test_per_member_samples_are_each_member_alone(through):
    lam = [0.2, 3.0, 40.0]
    y0 = torch.tensor([[1.0, -2.0]] * 3, dtype=torch.float64)
    times = TIMES[:100]
    lands = landing_times(times, [2.0, 4.0])
    f = Decay(lam)
    solver = dopri5(compile=False)
    if through == "loop":  # the rows' loop (any row count), run eagerly
        solver.compile = "auto"
        rows = EagerLoop(f, solver, unroll=True)
        solver.__dict__["_loops"] = {(id(f), True): (f, rows)}
    batch, out, ends = run(f, y0, times, lands, solver=solver)
    assert ends == lands  # a window of per-member steps ends where every member landed
    for b, rate in enumerate(lam):
        alone, one, _ = run(Decay([rate]), y0[b:b + 1], times, lands)
        torch.testing.assert_close(batch[:, b], alone[:, 0], rtol=1e-13, atol=1e-15)
        assert int(out.state.member_nfev[b]) == one.state.stats.nfev
    sol = torch.tensor([[exact(r, 1.0, t) for r in lam] for t in times], dtype=torch.float64)
    assert float((batch[:, :, 0] - sol).abs().max()) < 10 * (1e-8 + 1e-6 * float(sol.abs().max()))


def test_the_rows_loop_hands_back_each_rows_last_step():
    f = Decay([0.2, 3.0])
    solver = Dopri5(rtol=1e-6, atol=1e-8)
    step = member_step(EagerLoop(f, solver, unroll=False), f, 1e6)
    y = torch.ones(2, 1, dtype=torch.float64)
    col = torch.zeros(2, 1, dtype=torch.float64)
    got = step(col, col + 0.01, y, f(0.0, y), col.bool(), torch.zeros(2, 2, dtype=torch.long), col + 5.0,
               {"lam": f.lam}, col + 0.3)
    t, flags, last = got[0], got[6], DenseStep(*got[7])
    assert bool(flags.any())
    for r in flags.nonzero().flatten().tolist():  # a row past 0.3: its last step spans it
        assert float(last.t0[r]) < 0.3 <= float(t[r]) < 5.0
        mid = float(last.rows(torch.tensor([r]))(torch.tensor([[0.3]], dtype=torch.float64)))
        assert mid == pytest.approx(exact(f.lam[r].item(), 1.0, 0.3), abs=10 * (1e-8 + 1e-6 * 1.3))


@pytest.mark.parametrize("path", ["eager", "loop"])
def test_a_run_resumed_from_a_sample_inside_a_step_goes_on_exactly(path, tmp_path):
    from mwmr_torch.io.checkpoint import _kept, read

    y0 = torch.tensor([[1.0, -0.5]], dtype=torch.float64)
    times, lands = TIMES[:200], landing_times(TIMES[:200], [7.0])

    def solver_for(f):
        s = dopri5(compile=False)
        if path == "loop":
            s.compile = "auto"
            s.__dict__["_loops"] = {(id(f), False): (f, EagerLoop(f, s, unroll=False))}
        return s
    f = Decay([0.2])
    solver, snaps = solver_for(f), {}
    rows = []
    with torch.no_grad():
        st = solver.init(f, 0.0, y0)
        simulate(f, solver, st, times, lambda i, t, y, a: rows.append(y.clone()) or False, lead=2, blowup=1e6,
                 lands=lands, after_sample=lambda i, o: snaps.setdefault(i, o.state.snapshot()))
    # a sample whose step reaches past the next sample too: the resumed run starts inside it
    k = next(i for i, s in snaps.items() if s.t > times[i + 1])
    snap = snaps[k]
    assert isinstance(snap.dense, KeptSamples) and snap.dense.times[0] == times[k + 1]
    torch.save({"dense": _kept(snap.dense)}, tmp_path / "ck.pt")  # as a checkpoint keeps it
    snap.dense = KeptSamples(**read(tmp_path / "ck.pt")["dense"])
    f2 = Decay([0.2])
    solver2, again = solver_for(f2), []
    with torch.no_grad():
        simulate(f2, solver2, snap, times, lambda i, t, y, a: again.append(y.clone()) or False, lead=2, blowup=1e6,
                 lands=lands, start=k + 1)
    assert len(again) == len(times) - k - 1
    torch.testing.assert_close(torch.stack(again), torch.stack(rows[k + 1:]), rtol=0, atol=0)


def test_the_trajectory_does_not_depend_on_the_logging_interval():
    y0 = torch.tensor([[1.0]], dtype=torch.float64)
    fine, coarse = log_times(20.0, 0.05, [7.0]), log_times(20.0, 0.2, [7.0])
    a, out_a, _ = run(Decay([0.2]), y0, fine, landing_times(fine, [7.0], every=5.0))
    b, out_b, _ = run(Decay([0.2]), y0, coarse, landing_times(coarse, [7.0], every=5.0))
    assert out_a.state.stats.as_dict() == out_b.state.stats.as_dict()  # the same steps
    common = [fine.index(t) for t in coarse]
    torch.testing.assert_close(a[common], b, rtol=1e-14, atol=1e-15)
    # landing on every sample instead: the steps follow the grid
    _, out_c, _ = run(Decay([0.2]), y0, coarse, None)
    assert out_c.state.stats.nfev != out_b.state.stats.nfev
