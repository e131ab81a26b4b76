"""Every public object is documented, each documented callable names all its arguments."""
import inspect

import pytest

import mwmr_torch
from mwmr_torch import controllers
from mwmr_torch.analysis import diagnostics, metrics, policy_iteration
from mwmr_torch.apps import batch, bench, budgeted, compare, iterate, jobs, report, sweep
from mwmr_torch.apps import evaluate as evaluation
from mwmr_torch.apps import train as runner
from mwmr_torch.bases import ProductBasis, QuadraticMLPBasis, forward_tangents, grid_centres, random_centres, traced
from mwmr_torch.bases.polynomial import quadratic_form_weights
from mwmr_torch.controllers import lqr
from mwmr_torch.core import atomic, config, errors, registry, threads
from mwmr_torch.engine import components, points, rollout, session, starts
from mwmr_torch.engine import problem as build
from mwmr_torch.engine import simulation as engine
from mwmr_torch.io import checkpoint, events, recorder, rundir, tblog
from mwmr_torch.optimal import known as optimum
from mwmr_torch.solvers import base as solvers_base
from mwmr_torch.solvers import compiled as steploop
from mwmr_torch.solvers import judge, make_solver, verdict
from mwmr_torch.solvers.compiled import background
from mwmr_torch.solvers.controller import IntegralController
from mwmr_torch.solvers.dense import DenseStep, KeptSamples
from mwmr_torch.solvers.tableau import Tableau

PUBLIC = sorted(set(mwmr_torch.__all__))
EXTRA = [*[getattr(errors, n) for n in errors.__all__],
         build.build, build.vector, build.matrix, config.load, config.resolve, config.apply_overrides,
         runner.train, runner.resume, rundir.new_run_dir, recorder.summarize, engine.log_times, engine.landing_times,
         DenseStep, DenseStep.__call__, DenseStep.at, DenseStep.rows, KeptSamples, KeptSamples.at, make_solver,
         tblog.RunLogger, checkpoint.Checkpoint, compare.compare, rollout.run_controller, rollout.run_learner,
         compare.metrics, compare.ac29_config, diagnostics.excitation, diagnostics.theorem1_gains, diagnostics.care,
         diagnostics.linearized_error_system, diagnostics.lqr_tracking, report.report, report.load_run,
         report.summary_row, report.table, report.diagnose, points.build_extrapolation, build.build_trainer, build.batch_key,
         config.override_text,
         session.resample_points,
         session.RunSession, session.RunSession.begin, session.RunSession.run,
         session.RunSession.record, session.RunSession.wall, session.Sink, runner.Progress,
         sweep.sweep, sweep.resume, bench.resume, batch.run_group, batch.simulate, batch.finish_member, batch.LiveLogs,
         batch.LiveLogs.log, rundir.write_config, solvers_base.SolverState.snapshot, checkpoint.SampleLog,
         checkpoint.SampleLog.write, checkpoint.SampleLog.read,
         checkpoint.SampleLog.saved, *[getattr(jobs, n) for n in jobs.__all__], jobs.RayJobs.run, jobs.job_threads,
         *[getattr(budgeted, n) for n in budgeted.__all__ if callable(getattr(budgeted, n))],
         jobs.local_jobs, compare.trained_basis, compare.baselines, sweep.safe_name,
         registry.Registry, registry.Registry.register, registry.Registry.resolve, registry.create,
         registry.import_plugin, engine.simulate, build.per_member_keys, build.resolve_components,
         rundir.plugin_roots, runner.given_basis, atomic.atomic_write, atomic.WriteError, metrics.metrics, lqr.care,
         lqr.linearized_error_system, judge, verdict, IntegralController, IntegralController.propose, IntegralController.accept,
         checkpoint.read, config.check_device, evaluation.evaluate, rollout.rollout, rollout.Rollouts, rollout.Rollouts.to,
         rollout.batched_rollouts, evaluation.policy_scores_of, evaluation.optimal_scores_of, evaluation.computed_scores_of,
         evaluation.policy_scores, evaluation.lqr_scores, iterate.iterate, iterate.write, policy_iteration.sample_points,
         policy_iteration.evaluate_policy, policy_iteration.policy_iteration, starts.initial_weights, starts.lqr_value,
         points.reference_orbit, quadratic_form_weights, QuadraticMLPBasis, QuadraticMLPBasis.quadratic_index,
         steploop.SteppingLoop, steploop.SteppingLoop.forward, steploop.SteppingLoop.no_step, steploop.SteppingLoop.no_samples,
         steploop.SteppingLoop.last_steps, steploop.loop_for, steploop.compiled_loop,
         steploop.member_step, steploop.structure_key, steploop.rhs_tensors, steploop.cache_dir, steploop.cache_root,
         steploop.CompiledLoop,
         steploop.CompiledLoop.advance, steploop.CompiledLoop.advance_samples,
         steploop.samples_per_call, steploop.Package, steploop.loop_report, steploop.evaluation_for,
         steploop.EvaluationProgram, steploop.EvaluationProgram.forward, steploop.CompiledEvaluation,
         steploop.CompiledEvaluation.__call__, ProductBasis, ProductBasis.closed_form_product, forward_tangents, Tableau,
         Tableau.tensors, events.EventFile, events.EventFile.write,
         events.EventFile.summary, events.ScalarEncoder, events.event_bytes, events.masked_crc32c, events.varint,
         recorder.Recorder, recorder.Recorder.keep, recorder.Recorder.flush, tblog.sample_scalars, tblog.sample_tags,
         tblog.histogram_proto,
         tblog.RunLogger.scalar_vector, bench.bench, bench.load_suite, bench.score_cell, bench.write_tables,
         bench.evaluation_points, sweep.read_spec, evaluation.optimal_scores, starts.fitted_quadratic_weights,
         optimum.hjb_control,
         optimum.value_gradient, optimum.quadratic_state_cost, grid_centres, random_centres,
         threads.env_threads, threads.run_threads, threads.job_threads, threads.intra_op_threads,
         traced.trace, traced.prepared, traced.keep, traced.product, traced.product_by_reverse_mode, traced.needs_trace,
         background.PendingLoop, background.PendingLoop.ready, background.reap, steploop.structure_parts,
         steploop.what_is_new, steploop.dynamic_sizes,
         steploop.changeover, steploop.compiling_beside] + [getattr(controllers, n) for n in controllers.__all__] + [
         r._builtins[n] for r in (*components.REGISTRIES.values(), components.CONTROLLERS) for n in r.names()]


def documented_callables():
    for name in PUBLIC:
        obj = getattr(mwmr_torch, name)
        yield name, obj
        if inspect.isclass(obj):
            for attr, member in vars(obj).items():
                if inspect.isfunction(member) and not attr.startswith("_"):
                    yield f"{name}.{attr}", member
    for f in EXTRA:
        yield f.__qualname__, f


def params_of(obj):
    target = obj.__init__ if inspect.isclass(obj) else obj
    try:
        sig = inspect.signature(target)
    except (TypeError, ValueError):
        return []
    return [p for p in sig.parameters if p not in ("self", "cls") and not p.startswith("_")
            and sig.parameters[p].kind not in (inspect.Parameter.VAR_POSITIONAL,)]


@pytest.mark.parametrize("name,obj", list(documented_callables()), ids=lambda v: v if isinstance(v, str) else "")
def test_documented_with_arguments(name, obj):
    doc = inspect.getdoc(obj)
    assert doc, f"{name} has no docstring"
    if inspect.isclass(obj) and obj.__init__ is object.__init__:
        return
    # inherited constructors are documented on the base ("Args: as ...")
    if inspect.isclass(obj) and "__init__" not in vars(obj):
        return
    documented = documented_args(doc)
    missing = [p for p in params_of(obj) if p not in documented]
    assert not missing, f"{name}: arguments not documented in its Args section: {missing}"


def documented_args(doc: str) -> set[str]:
    """The names an ``Args:`` (or a dataclass's ``Attributes:``) section documents, one ``name: text`` entry per argument (a
    name merely mentioned in prose does not count)."""
    import re

    names, inside = set(), False
    for line in doc.splitlines():
        if re.match(r"^\s*(Args|Attributes):\s*$", line):  # a dataclass's fields are its arguments
            inside = True
            continue
        if inside and re.match(r"^\S", line):  # the next section (Returns:, Raises:, …) ends it
            inside = False
        m = re.match(r"^\s{2,}\*{0,2}(\w+)(\s*\([^)]*\))?:", line) if inside else None
        if m:
            names.add(m.group(1))
    return names


def test_documented_args_reads_only_the_args_section():
    doc = "Do it with t and y.\n\nArgs:\n    x: the state.\n    **kw: more.\n\nReturns:\n    y: no argument."
    assert documented_args(doc) == {"x", "kw"}


def test_readme_custom_basis_example_runs(tmp_path, monkeypatch):
    """The README's Python example runs as printed and learns V* = 0.5x1² + x2²."""
    import json
    import re

    import torch
    from conftest import ROOT

    text = (ROOT / "README.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    torch.manual_seed(123)  # the example seeds its own directions: this must not matter
    scope = {}
    exec(compile(code, "README.md", "exec"), scope)
    s = json.loads((scope["run_dir"] / "summary.json").read_text())
    assert s["status"] == "completed" and "basis_exponents" not in s
    assert s["components"]["basis.kind"] == {"given": "SquaredLinear"}
    x = torch.rand(200, 2) * 2 - 1
    basis = scope["SquaredLinear"](2, 3)  # the same seeded directions
    v_hat = (basis(x) * torch.tensor(s["critic_weights"])).sum(-1).detach()
    v_star = 0.5 * x[:, 0] ** 2 + x[:, 1] ** 2
    assert float(torch.linalg.norm(v_hat - v_star) / torch.linalg.norm(v_star)) < 1e-6  # measured: ~1e-8


def test_ci_installs_and_tests_exactly_as_the_readme_says():
    from conftest import ROOT

    readme = (ROOT / "README.md").read_text()
    block = readme.split("```bash", 1)[1].split("```", 1)[0]
    commands = [line.split("#", 1)[0].strip() for line in block.strip().splitlines()]
    ci = (ROOT / ".ci" / "run").read_text()
    assert commands[0].startswith("python -m pip install") and commands[0] in ci
    assert commands[1] == "python -m pytest -q" and commands[1] in ci
    assert commands[2].startswith("mwmr-torch train configs/")
    assert "`python -m pytest -q -m slow`" in readme and "python -m pytest -q -m slow" in ci  # the claims run in CI
