"""Every public object is documented, each documented callable names all its arguments."""
import inspect

import pytest

import mwmr_torch
from mwmr_torch import build, config, runner, tblog
from mwmr_torch.solvers import make_solver

PUBLIC = sorted(set(mwmr_torch.__all__))
EXTRA = [build.build, build.vector, build.matrix, config.load, config.resolve, config.apply_overrides,
         runner.train, runner.new_run_dir, runner.summarize, runner.log_times, make_solver, tblog.RunLogger]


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
    missing = [p for p in params_of(obj) if p not in doc and f"**{p}" not in doc]
    assert not missing, f"{name}: arguments not documented: {missing}"
