import math
import warnings

import pytest
import torch

from mwmr_torch import RK4, Dopri5, Euler, StepSizeUnderflow, make_solver


# problems with known solutions: (rhs, y0 (B, D), exact(t, y0))
def decay():
    lam = torch.tensor([[-1.0, -0.3, -2.0]])
    return (lambda t, y: lam.to(y.dtype) * y, torch.tensor([[1.0, 2.0, -1.0]]),
            lambda t, y0: y0 * torch.exp(lam.to(y0.dtype) * t))


def oscillator():
    w = 2.0
    return (lambda t, y: torch.stack((y[:, 1], -w * w * y[:, 0]), -1), torch.tensor([[1.0, 0.0], [0.0, 2.0]]),
            lambda t, y0: torch.stack((y0[:, 0] * math.cos(w * t) + y0[:, 1] / w * math.sin(w * t),
                                       -w * y0[:, 0] * math.sin(w * t) + y0[:, 1] * math.cos(w * t)), -1))


def forced():
    # y' = cos(t) - y, y(0) = 0: y = (cos t + sin t - e^{-t})/2 (time-dependent right-hand side)
    return (lambda t, y: math.cos(t) - y, torch.tensor([[0.0]]),
            lambda t, y0: torch.full_like(y0, (math.cos(t) + math.sin(t) - math.exp(-t)) / 2))


PROBLEMS = {"decay": decay, "oscillator": oscillator, "forced": forced}


def solve(solver, f, y0, T):
    st = solver.init(f, 0.0, y0)
    st = solver.advance(f, st, T)
    assert st.t == T
    return st


@pytest.mark.parametrize("name", PROBLEMS)
@pytest.mark.parametrize("cls,order", [(Euler, 1), (RK4, 4)])
def test_fixed_step_order(cls, order, name):
    f, y0, exact = PROBLEMS[name]()
    T = 2.0
    errs = []
    for dt in (0.1, 0.05, 0.025):
        y = solve(cls(dt), f, y0, T).y
        errs.append(float((y - exact(T, y0)).abs().max()))
    rates = [math.log2(errs[i] / errs[i + 1]) for i in range(2)]
    assert all(abs(r - order) < 0.25 for r in rates), rates


@pytest.mark.parametrize("step_size", ["per_member", "shared"])
@pytest.mark.parametrize("name", PROBLEMS)
def test_dopri5_error_follows_tolerance(name, step_size):
    f, y0, exact = PROBLEMS[name]()
    T = 5.0
    errs = {}
    for tol in (1e-4, 1e-6, 1e-8, 1e-10):
        solver = Dopri5(rtol=tol, atol=tol, step_size=step_size)
        st = solve(solver, f, y0, T)
        errs[tol] = float((st.y - exact(T, y0)).abs().max())
        assert errs[tol] < 50 * tol, (tol, errs[tol])
        starts = y0.shape[0] if solver.per_member(y0) else 1  # per member: each member's evaluations
        assert st.stats.nfev == starts * 2 + 6 * (st.stats.n_accepted + st.stats.n_rejected)
    # tolerance-proportional: each 100× tighter tolerance buys at least 10× accuracy
    tols = sorted(errs, reverse=True)
    for a, b in zip(tols, tols[1:]):
        assert errs[b] < errs[a] / 10


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("solver", [Euler(0.01), RK4(0.01), Dopri5(rtol=1e-5, atol=1e-6)])
def test_dtype_is_kept(solver, dtype):
    f, y0, exact = oscillator()
    y0 = y0.to(dtype)
    st = solve(solver, f, y0, 1.0)
    assert st.y.dtype == dtype
    # Euler: global error ≈ dt·ω²·T·|y|/2 = 0.04 here
    tol = 0.06 if isinstance(solver, Euler) else (1e-4 if dtype == torch.float32 else 1e-5)
    assert float((st.y - exact(1.0, y0)).abs().max()) < tol


def test_batch_members_integrate_independently_for_fixed_steps():
    f, y0, _ = decay()
    y0b = torch.cat((y0, 3 * y0))
    yb = solve(RK4(0.1), f, y0b, 1.0).y
    torch.testing.assert_close(yb[1], solve(RK4(0.1), f, 3 * y0, 1.0).y[0], rtol=0, atol=0)


def test_underflow_is_an_error():
    def f(t, y):
        return y * y  # blows up at t = 1 from y = 1
    solver = Dopri5(rtol=1e-8, atol=1e-8, min_step=1e-8)
    with pytest.raises(StepSizeUnderflow) as info:
        solve(solver, f, torch.ones(1, 1), 2.0)
    assert 0.99 < info.value.t < 1.0


def test_non_finite_stage_is_rejected_not_accepted():
    calls = []

    def f(t, y):
        calls.append(float(t))
        return torch.full_like(y, math.nan) if t > 0.55 else -y

    solver = Dopri5(rtol=1e-6, atol=1e-8, min_step=1e-6)
    st = solver.init(f, 0.0, torch.ones(1, 1, dtype=torch.float64))
    accepted = []
    with pytest.raises(StepSizeUnderflow) as err:
        while st.t < 1.0:
            st = solver.step(f, st, 1.0)
            accepted.append((st.t, float(st.y)))
    t_last, y_last = accepted[-1]
    assert all(math.isfinite(y) for _, y in accepted)  # no step with a NaN stage was accepted
    assert t_last <= 0.55 and err.value.t == t_last  # the steps reaching past 0.55 were all rejected
    assert y_last == pytest.approx(math.exp(-t_last), rel=1e-6)  # and the accepted ones are right
    assert sum(c > 0.55 for c in calls) >= 10  # NaN stages were met, again and again, and refused


def test_step_interface_lands_on_stops_and_respects_max_step():
    f, y0, _ = oscillator()
    solver = Dopri5(rtol=1e-3, atol=1e-3, max_step=0.05)
    st = solver.init(f, 0.0, y0)
    ts = []
    while st.t < 0.33:
        st = solver.step(f, st, 0.33)
        ts.append(st.t)
    assert ts[-1] == 0.33
    assert max(b - a for a, b in zip([0.0] + ts, ts)) <= 0.05 + 1e-15


def test_make_solver():
    assert isinstance(make_solver("rk4", 0.1), RK4)
    assert isinstance(make_solver("dopri5", rtol=1e-3), Dopri5)
    with pytest.raises(ValueError):
        make_solver("rk5", 0.1)
    with pytest.raises(ValueError):
        Euler(0.0)


def test_dopri5_start_with_an_overflowing_derivative_does_not_crash():
    def f(t, y):
        return torch.full_like(y, 1e308) * 10  # inf
    solver = Dopri5(rtol=1e-6, atol=1e-8, min_step=1e-8)
    with pytest.raises(StepSizeUnderflow):
        solve(solver, f, torch.ones(1, 2), 1.0)


def _learn_half_second(*overrides):
    from conftest import CONFIGS

    from mwmr_torch.core.config import load
    from mwmr_torch.engine.problem import build
    p = build(load(CONFIGS / "vl2010_nonlinear.yaml", ["duration=0.5", *overrides]))
    with torch.no_grad():
        st = p.solver.advance(p.learner, p.solver.init(p.learner, 0.0, p.y0), 0.5)
    return st


def test_compiled_step_equals_the_eager_step():
    eager = _learn_half_second()
    compiled = _learn_half_second("solver.compile=true")
    assert compiled.stats.as_dict() == eager.stats.as_dict()
    assert torch.allclose(compiled.y, eager.y, rtol=1e-12, atol=1e-14)


def test_compile_failure_falls_back_to_eager_with_a_warning(monkeypatch):
    import torch._inductor.exc as inductor_exc

    def broken_compile(fn, **kw):
        def call(*args):
            raise inductor_exc.CppCompileError(["c++"], "no C++ compiler here")
        return call

    eager = _learn_half_second()
    monkeypatch.setattr(torch, "compile", broken_compile)
    with pytest.warns(RuntimeWarning, match="torch.compile failed.*stepping eagerly"):
        fallback = _learn_half_second("solver.compile=true")
    assert torch.equal(fallback.y, eager.y)


def test_errors_of_the_right_hand_side_are_not_hidden_by_the_fallback():
    solver = Dopri5(compile=True)

    def bad(t, y):
        raise ValueError("shape mismatch in the user's model")

    state = solver.init(lambda t, y: -y, 0.0, torch.ones(1, 2, dtype=torch.float64))
    # dynamo reports the error as untraceable; the eager retry then raises it as it is
    with pytest.raises(ValueError, match="shape mismatch"), pytest.warns(RuntimeWarning):
        solver.step(bad, state, 1.0)


class Decay(torch.nn.Module):
    """dy/dt = −λ_b y with one rate per batch member, selectable by rows."""

    per_member = ("lam",)

    def __init__(self, lam):
        super().__init__()
        self.register_buffer("lam", torch.as_tensor(lam, dtype=torch.float64))

    def forward(self, t, y):
        return -self.lam.reshape(-1, 1) * y

    def member_tensors(self):
        return {"lam": self.lam}


def test_per_member_steps_are_the_steps_each_member_takes_alone():
    lam = [0.5, 3.0, 40.0]
    y0 = torch.tensor([[1.0, -2.0]] * 3, dtype=torch.float64)
    batch = solve(Dopri5(rtol=1e-8, atol=1e-10), Decay(lam), y0, 2.0)
    shared = solve(Dopri5(rtol=1e-8, atol=1e-10, step_size="shared"), Decay(lam), y0, 2.0)
    exact = y0 * torch.exp(-torch.tensor(lam, dtype=torch.float64).reshape(-1, 1) * 2.0)
    for b, rate in enumerate(lam):
        alone = solve(Dopri5(rtol=1e-8, atol=1e-10), Decay([rate]), y0[b:b + 1], 2.0)
        assert int(batch.member_nfev[b]) == alone.stats.nfev
        torch.testing.assert_close(batch.y[b], alone.y[0], rtol=1e-13, atol=1e-15)
    torch.testing.assert_close(batch.y, exact, rtol=1e-6, atol=1e-9)
    # the stiff member no longer sets the others' steps; the sum is what the batch costs
    assert batch.stats.nfev == int(batch.member_nfev.sum())
    assert int(batch.member_nfev[0]) < int(batch.member_nfev[2]) / 3
    assert batch.stats.nfev < 3 * shared.stats.nfev / 2


def test_per_member_steps_without_row_selection_idle_the_finished_members():
    lam = torch.tensor([[0.5], [3.0], [40.0]], dtype=torch.float64)
    y0 = torch.ones(3, 1, dtype=torch.float64)
    plain = solve(Dopri5(rtol=1e-8, atol=1e-10), lambda t, y: -lam * y, y0, 2.0)
    selectable = solve(Dopri5(rtol=1e-8, atol=1e-10), Decay(lam[:, 0]), y0, 2.0)
    assert torch.equal(plain.member_nfev, selectable.member_nfev)
    torch.testing.assert_close(plain.y, selectable.y, rtol=1e-13, atol=0)


@pytest.mark.parametrize("selectable", [True, False])
def test_a_member_whose_step_underflows_stops_alone(selectable):
    class Blowup(Decay):
        def forward(self, t, y):  # member 1: y' = y², singular at t = 1; the others decay
            return torch.where(self.lam.reshape(-1, 1) < 0, y * y, -self.lam.reshape(-1, 1) * y)

    f = Blowup([1.0, -1.0, 2.0])
    if not selectable:
        f = f.forward
    solver = Dopri5(rtol=1e-8, atol=1e-8, min_step=1e-8)
    st = solve(solver, f, torch.ones(3, 1, dtype=torch.float64), 2.0)
    assert list(st.stopped) == [1] and "fell below the minimum" in st.stopped[1][1]
    assert st.active.tolist() == [True, False, True]
    assert 0.99 < st.stopped[1][0] < 1.0
    torch.testing.assert_close(st.y[[0, 2], 0], torch.exp(-torch.tensor([2.0, 4.0], dtype=torch.float64)),
                               rtol=1e-6, atol=0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_per_member_stepping_keeps_the_dtype(dtype):
    f, y0, exact = oscillator()
    st = solve(Dopri5(rtol=1e-5, atol=1e-6), f, y0.to(dtype), 1.0)
    assert st.y.dtype == dtype and st.dt.dtype == dtype
    assert float((st.y - exact(1.0, y0.to(dtype))).abs().max()) < (1e-4 if dtype == torch.float32 else 1e-5)


def test_compiled_per_member_step_equals_the_eager_one():
    lam = [0.5, 3.0, 40.0, 7.0]
    y0 = torch.ones(4, 2, dtype=torch.float64)
    eager = solve(Dopri5(rtol=1e-8, atol=1e-10), Decay(lam), y0, 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no silent fallback to eager stepping
        compiled = solve(Dopri5(rtol=1e-8, atol=1e-10, compile=True), Decay(lam), y0, 1.0)
    assert torch.equal(eager.member_nfev, compiled.member_nfev)
    torch.testing.assert_close(compiled.y, eager.y, rtol=1e-13, atol=1e-15)


def test_step_size_choice_is_checked():
    with pytest.raises(ValueError, match="step_size"):
        Dopri5(step_size="each")


@pytest.mark.parametrize("selectable", [True, False])
def test_members_run_through_the_sample_times_without_waiting(selectable):
    lam = [0.5, 3.0, 40.0]
    times = [0.25, 0.5, 1.0, 1.5, 2.0]
    y0 = torch.tensor([[1.0, -2.0]] * 3, dtype=torch.float64)
    f = Decay(lam) if selectable else (lambda t, y: -torch.tensor(lam, dtype=y.dtype).reshape(-1, 1) * y)
    solver = Dopri5(rtol=1e-8, atol=1e-10)
    st, kept = solver.advance_through(f, solver.init(f, 0.0, y0), times)
    assert kept.shape == (5, 3, 2) and st.t == 2.0 and torch.equal(st.y, kept[-1])
    for b, rate in enumerate(lam):  # alone, landing on the same times one advance at a time
        one = Dopri5(rtol=1e-8, atol=1e-10)
        s1 = one.init(Decay([rate]), 0.0, y0[b:b + 1])
        for j, t in enumerate(times):
            s1 = one.advance(Decay([rate]), s1, t)
            torch.testing.assert_close(kept[j, b], s1.y[0], rtol=1e-13, atol=1e-15)
        assert int(st.member_nfev[b]) == s1.stats.nfev
    exact = y0 * torch.exp(-torch.tensor(lam, dtype=torch.float64).reshape(-1, 1) * torch.tensor(times).reshape(-1, 1, 1))
    torch.testing.assert_close(kept, exact, rtol=1e-6, atol=1e-9)


def test_a_member_non_finite_at_the_start_stops_instead_of_stepping_forever():
    class Poisoned(Decay):
        def forward(self, t, y):  # member 1 turns NaN as soon as t > 0 (Hairer's probe step)
            bad = (self.lam.reshape(-1, 1) < 0) & (torch.as_tensor(t) > 0)
            return torch.where(bad, torch.full_like(y, math.nan), -self.lam.reshape(-1, 1).abs() * y)

    st = solve(Dopri5(rtol=1e-6, atol=1e-8), Poisoned([1.0, -1.0]), torch.ones(2, 1, dtype=torch.float64), 1.0)
    assert list(st.stopped) == [1] and st.stopped[1][0] == 0.0 and "fell below the minimum" in st.stopped[1][1]
    torch.testing.assert_close(st.y[0], torch.exp(torch.tensor([-1.0], dtype=torch.float64)), rtol=1e-5, atol=0)


@pytest.mark.parametrize("step_size", ["shared", "per_member"])
def test_a_state_without_its_derivative_is_stepped_as_one_with_it(step_size):
    """After a sample changed the right-hand side the engine drops the kept f(t, y)
    (``state.f = None``); the next step evaluates it (counted) and steps exactly as if given."""
    lam = [0.5, 3.0]
    f = Decay(lam)
    y0 = torch.tensor([[1.0, -2.0]] * 2, dtype=torch.float64)
    runs = []
    for drop in (False, True):
        solver = Dopri5(rtol=1e-8, atol=1e-10, step_size=step_size)
        st = solver.init(f, 0.0, y0)
        st = solver.advance(f, st, 0.5)
        n = st.stats.nfev
        if drop:
            st.f = None
        st = solver.advance(f, st, 1.0)
        runs.append((st.y, st.stats.nfev - n))
    (y_kept, n_kept), (y_dropped, n_dropped) = runs
    torch.testing.assert_close(y_dropped, y_kept, rtol=0, atol=0)
    assert n_dropped == n_kept + (1 if step_size == "shared" else 2)  # f(t, y) once, for every row
