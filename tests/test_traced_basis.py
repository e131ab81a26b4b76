"""Autograd's ∇φ·V traced into aten (mwmr_torch/bases/traced.py) equals the bases' closed forms
at any row count and number of directions (one trace, symbolic sizes), in float64 and float32;
an untraceable basis is told in one line; and a forward-only basis compiles into the stepping
loop and takes the built-in basis' steps (slow: the per-member and whole-step loops too)."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from torch import nn

from mwmr_torch.bases import MLPBasis, ModuleBasis, QuadraticMLPBasis, RBFBasis, StaFBasis, monomials, paper51, traced
from mwmr_torch.bases.base import Basis

DATA = Path(__file__).resolve().parent / "data"

BASES = {
    "poly_2_4": lambda: monomials(2, [2, 3, 4]),
    "paper51": paper51,
    "mlp": lambda: MLPBasis(3, 5, widths=[7], activation="tanh", seed=1),
    "quadratic_mlp": lambda: QuadraticMLPBasis(4, 2, size=6, widths=[5], seed=2),
    "rbf": lambda: RBFBasis(torch.randn(6, 2, generator=torch.Generator().manual_seed(3)), width=0.7),
    "staf": lambda: StaFBasis(torch.randn(3, 2, generator=torch.Generator().manual_seed(4)), dbar=0.1, v2=0.5),
}


def closed(basis, z, V):
    """φ and ∇φ·V from the basis' closed form (its ``auto`` mode)."""
    phi, dphi = basis.value_and_jacobian(z)
    return phi, dphi @ V


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
@pytest.mark.parametrize("name", list(BASES))
def test_the_traced_product_equals_the_closed_form_at_any_rows_and_directions(name, dtype):
    basis = BASES[name]().to(dtype)
    names, graph = traced.trace(basis, dtype, "cpu")  # one trace ...
    g = torch.Generator().manual_seed(0)
    tol = {"rtol": 1e-12, "atol": 1e-12} if dtype == torch.float64 else {"rtol": 2e-5, "atol": 2e-5}
    for rows, k in ((1, 1), (7, 3), (64, 4), (2, basis.in_dim)):  # ... serves every call site's sizes
        z = (0.8 * torch.randn(rows, basis.in_dim, generator=g, dtype=torch.float64)).to(dtype)
        V = torch.randn(rows, basis.in_dim, k, generator=g, dtype=torch.float64).to(dtype)
        tensors = [dict(list(basis.named_parameters()) + list(basis.named_buffers()))[n] for n in names]
        phi, dphi_V = graph(*tensors, z, V)
        want_phi, want = closed(basis, z, V)
        assert phi.dtype == dphi_V.dtype == dtype and dphi_V.shape == (rows, basis.size, k)
        torch.testing.assert_close(phi, want_phi, **tol)
        torch.testing.assert_close(dphi_V, want, **tol)


def test_the_traced_graph_reads_the_tensors_it_is_given():
    """The basis' tensors are inputs of the graph (a compiled loop's values, not the trace's)."""
    basis = MLPBasis(2, 3, widths=[4], seed=0)
    names, graph = traced.trace(basis, torch.float64, "cpu")
    z, V = torch.randn(5, 2, dtype=torch.float64), torch.randn(5, 2, 2, dtype=torch.float64)
    tensors = [dict(list(basis.named_parameters()) + list(basis.named_buffers()))[n] for n in names]
    before = graph(*tensors, z, V)[1]
    other = MLPBasis(2, 3, widths=[4], seed=7)
    moved = [dict(list(other.named_parameters()) + list(other.named_buffers()))[n] for n in names]
    torch.testing.assert_close(graph(*moved, z, V)[1], closed(other, z, V)[1], rtol=1e-12, atol=1e-12)
    assert not torch.allclose(before, graph(*moved, z, V)[1])


class Squares(nn.Module):
    def forward(self, z):
        return z * z


class Branchy(Basis):
    in_dim, size = 2, 2

    def forward(self, z):
        if float(z.sum()) > 0:  # a branch on a tensor's value: cannot be traced
            return z * z
        return z.abs()


def test_which_bases_take_their_gradient_from_autograd():
    assert traced.needs_trace(ModuleBasis(Squares(), 2, 2))
    assert traced.needs_trace(Branchy())
    assert not traced.needs_trace(monomials(2, [2]))
    assert not traced.needs_trace(RBFBasis(torch.zeros(2, 2)))
    forward = monomials(2, [2])
    forward.jacobian_mode = "reverse"  # a built-in asked to use autograd is traced too
    assert traced.needs_trace(forward)


def test_a_basis_that_cannot_be_traced_says_why_in_one_line():
    with pytest.raises(traced.BasisTraceError) as err:
        traced.trace(Branchy(), torch.float64, "cpu")
    text = str(err.value)
    assert "\n" not in text and text.startswith("the basis Branchy cannot be traced for the compiled loop")
    assert "depends on tensor values in Python" in text


def test_prepared_traces_drop_on_leaving():
    basis = ModuleBasis(Squares(), 2, 2)
    holder = nn.ModuleDict({"b": basis, "closed": monomials(2, [2])})
    with traced.prepared(holder, torch.float64, "cpu") as got:
        assert got == [basis]
        assert traced._GRAPHS[basis]
    assert not traced._GRAPHS.get(basis)


def _vrabie(basis_kind, *sets):
    from mwmr_torch.core.config import load
    from mwmr_torch.engine.problem import build

    sys.path.insert(0, str(DATA / "plugin_lqr"))
    overrides = [f"basis.kind={basis_kind}", "basis.degrees=null", "duration=3", *sets]
    return build(load(Path(__file__).resolve().parents[1] / "configs" / "vrabie2009.yaml", overrides))


def _run(p, compiled):
    from mwmr_torch.engine.simulation import log_times, simulate

    cfg = p.configs[0]
    with torch.no_grad():
        state = p.solver.init(p.learner, 0.0, p.y0)
        if compiled is None:
            p.solver.compile = False
        else:
            p.solver.__dict__["_loops"] = {(id(p.learner), False): (p.learner, compiled)}
        return simulate(p.learner, p.solver, state, log_times(3.0, 0.1, []), lambda *a: False,
                        lead=p.learner.slices["xr"].stop, blowup=cfg["solver"]["blowup"])


def test_a_forward_only_plugin_basis_compiles_and_takes_the_built_in_bases_steps(tmp_path, monkeypatch):
    """tests/data/plugin_lqr/my_basis.py's Quadratic (a plain nn.Module: ∇φ by autograd) holds
    the built-in degree-2 monomials of configs/vrabie2009.yaml: compiled, it takes the eager
    built-in run's steps and learns its weights."""
    from mwmr_torch.solvers.compiled import loop_for, loop_report

    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path))
    p = _vrabie("my_basis:Quadratic", "solver.compile=true", "solver.loop=stage")
    compiled = loop_for(p.solver, p.learner, p.y0, p.learner.slices["xr"].stop, 3.0)
    assert compiled is not None, loop_report(p.solver, p.learner)["loop_reason"]
    looped = _run(p, compiled)
    eager = _run(_vrabie("polynomial"), None)
    assert looped.state.stats.nfev == eager.state.stats.nfev
    torch.testing.assert_close(looped.state.y, eager.state.y, rtol=1e-10, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("members,dtype", [(2, "float32")], ids=["per-member-f32"])
def test_a_forward_only_basis_compiles_for_per_member_batches_and_float32(members, dtype, tmp_path, monkeypatch):
    """The forward-only basis through the rows' loop of any row count (two members with their
    own critic gains), in float32, equals the eager built-in run (one compile for both: the
    traced ∇φ of a batch of one in float64 is the default suite's, to 1e-10, and the rows' loop
    of the built-in bases test_loop's, to the last bit)."""
    from mwmr_torch.core.config import load
    from mwmr_torch.engine.problem import build
    from mwmr_torch.engine.simulation import log_times, simulate
    from mwmr_torch.solvers.compiled import loop_for, loop_report
    from mwmr_torch.solvers.per_member import member_tensors

    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path))
    sys.path.insert(0, str(DATA / "plugin_lqr"))
    root = Path(__file__).resolve().parents[1] / "configs" / "vrabie2009.yaml"

    def batch(kind, compile):
        return build([load(root, [f"basis.kind={kind}", "basis.degrees=null", "duration=2", f"critic.eta_c={g}", f"dtype={dtype}",
                                  f"solver.compile={compile}", "solver.loop=stage", "solver.rtol=1e-6",
                                  "solver.atol=1e-8"]) for g in (5.0, 10.0)[:members]])

    def run(p):
        with torch.no_grad():
            return simulate(p.learner, p.solver, p.solver.init(p.learner, 0.0, p.y0), log_times(2.0, 0.1, []),
                            lambda *a: False, lead=p.learner.slices["xr"].stop, blowup=1e6)
    p = batch("my_basis:Quadratic", "true")
    rows = list(member_tensors(p.learner)) if members > 1 else None
    assert loop_for(p.solver, p.learner, p.y0, p.learner.slices["xr"].stop, 2.0, members=rows) is not None
    out = run(p)
    assert loop_report(p.solver, p.learner)["loop"] == "compiled"
    ref = run(batch("polynomial", "false"))
    tol = {"rtol": 1e-9, "atol": 1e-11} if dtype == "float64" else {"rtol": 1e-4, "atol": 1e-5}
    assert out.state.y.dtype == (torch.float64 if dtype == "float64" else torch.float32)
    torch.testing.assert_close(out.state.y, ref.state.y, **tol)


@pytest.mark.slow
def test_the_plugin_basis_example_learns_the_optimal_value(tmp_path):
    """examples/plugin_basis/config.yaml as written (its forward-only Chebyshev basis), eager:
    V* = 0.5x1² + x2² is 1.0·T2(x1/2) + 2.0·T2(x2/2) + a constant on its 14 terms."""
    import json

    from conftest import ROOT, cli

    r = cli("train", str(ROOT / "examples" / "plugin_basis" / "config.yaml"), "--out", str(tmp_path),
            "--set", "solver.compile=false", "--no-progress")
    assert r.returncode == 0, r.stderr
    (run,) = tmp_path.iterdir()
    w = json.loads((run / "summary.json").read_text())["critic_weights"]
    assert len(w) == 14
    assert w[1] == pytest.approx(2.0, abs=1e-6) and w[8] == pytest.approx(1.0, abs=1e-6)  # T0T2, T2T0
    assert max(abs(v) for i, v in enumerate(w) if i not in (1, 8)) < 1e-6


def test_an_untraceable_basis_with_compile_true_warns_and_steps_eagerly(tmp_path, monkeypatch):
    """solver.compile: true with a basis that branches on a tensor's value: the loop's compile
    fails saying why, the eager step's torch.compile too (one warning each), the run completes."""
    import warnings

    from mwmr_torch.core.config import load
    from mwmr_torch.engine.problem import build
    from mwmr_torch.solvers.compiled import loop_report

    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path))
    cfg = load(Path(__file__).resolve().parents[1] / "configs" / "vrabie2009.yaml",
               ["duration=0.3", "solver.compile=true", "solver.loop=stage", "critic.W0=0.1", "actor.W0=0.1"])
    p = build(cfg, basis=Branchy())
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        out = _run_for(p, 0.3)
    told = [str(w.message) for w in seen if issubclass(w.category, RuntimeWarning)]
    assert any("the basis Branchy cannot be traced for the compiled loop" in m and m.startswith(
        "compiling the stepping loop failed") for m in told), told
    assert any(m.startswith("torch.compile failed (the basis Branchy cannot be traced") for m in told), told
    assert out.samples == [3] and not out.status[0].diverged
    assert "cannot be traced" in loop_report(p.solver, p.learner)["loop_reason"]


def _run_for(p, duration):
    from mwmr_torch.engine.simulation import log_times, simulate

    with torch.no_grad():
        return simulate(p.learner, p.solver, p.solver.init(p.learner, 0.0, p.y0), log_times(duration, 0.1, []),
                        lambda *a: False, lead=p.learner.slices["xr"].stop, blowup=1e6)
