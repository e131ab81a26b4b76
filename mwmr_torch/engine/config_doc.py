"""The config reference, generated: the framework's keys from :data:`~mwmr_torch.core.config.SCHEMA`
(default, kind, choices and bounds from the schema itself, the meaning from :data:`KEY_DOCS`, one
line per key, tested to cover the schema exactly), then every built-in component's parameters from
the component itself (its signature's defaults, its ``schema``'s checks, its ``per_member``, its
docstring's ``Args``) — the same source a plugin's parameters have. ``docs/CONFIG.md`` is this
module's output; ``tests/test_config_doc.py`` checks that it still is::

    python -m mwmr_torch.engine.config_doc > docs/CONFIG.md
"""
from __future__ import annotations

import inspect
import math
import re
import sys

from ..core.config import SCHEMA, Key, _leaves, dotted
from ..core.registry import REQUIRED, Component
from .components import REGISTRIES
from .problem import CONTEXT

PARAMS_DOC = ("the component's parameters as a mapping: the same as writing them in the section itself (one "
              "place each); the parameters of each built-in are listed under Components below")

#: what each key means (the schema says its default, kind, choices and bounds)
KEY_DOCS: dict[str, str] = {
    "name": "the run's name: its folder is `runs/<name>-<time>/`",
    "seed": "seeds torch's generator (probing, random features and centres, extrapolation points)",
    "duration": "simulated seconds",
    "device": "`cpu`, `cuda`, `cuda:N`, `mps` where torch has them (one that is not here: one line, exit 2); "
              "the whole problem is built, checked, then moved there",
    "dtype": "precision of the whole simulation",
    "plugin_path": "folders searched first for `module:Name` components; `load` adds the config file's own folder, "
                   "`train` records each plugin's import folder in the run's config.yaml",
    "plant.kind": "mecanum3 (1)–(8) | linear | vl2010 | vrabie2009 | oscillator | `module:Name`",
    "plant.params": PARAMS_DOC,
    "plant.x0": "the initial state (the plant's default when unset)",
    "task.kind": "tracking (the error system (10)–(13) of a reference) | regulation (to the origin)",
    "task.reference.kind": "harmonic (9) | `module:Name`",
    "task.reference.params": PARAMS_DOC,
    "cost.Q": "state weight of (14): a scalar times I, a list for the diagonal, or a matrix",
    "cost.R": "input weight of (14), as Q",
    "cost.discount": "γ of (14)'s e^{−γt}",
    "cost.lambda_m.kind": "λ_M²(z): none | quadratic (κ‖e‖²; the same as Q + κI) | `module:Name` "
                          "(an nn.Module z → (B,), ≥ 0)",
    "cost.lambda_m.params": PARAMS_DOC,
    "basis.kind": "paper51 (the paper's 51 terms) | polynomial | mlp | quadratic_mlp | staf | rbf | `module:Name`",
    "basis.params": PARAMS_DOC,
    "basis.train.lr": "learning rate of the hidden layers on δ² (0: fixed, random features)",
    "basis.train.every": "simulated seconds between hidden-layer updates",
    "basis.train.optimizer": "the hidden layers' optimizer",
    "basis.train.steps": "optimizer steps per update",
    "critic.law": "normalized_ls (29) | gradient (VL2010) | staf (the StaF authors' code) | `module:Name`; "
                  "the law's gains (eta_c, beta, …) are written beside it, as listed under Components",
    "critic.params": PARAMS_DOC,
    "critic.W0": "Ŵc(0): a number, a list of N, `{P: matrix}` (the weights of V₀ = eᵀPe; a least-squares fit "
                 "on bases without e_ie_j terms), `lqr` (the LQR's own P) or `{fit: lqr}` / `{fit: module:Name}` "
                 "(a fair start on any basis: fitted to the LQR's value, or a plugin policy's `value(z)`)",
    "critic.Gamma0": "Γ(0): a scalar times I, a diagonal or a matrix",
    "critic.extrapolation.points": "K Bellman-error extrapolation points [24] (0: off)",
    "critic.extrapolation.sampler": "box | grid (kⁿ fixed points) | reference | orbit (x_r from the reference's "
                                    "whole run) | state (around each member's current state, StaF)",
    "critic.extrapolation.box": "half-widths of the sampled region: a scalar or one per sampled coordinate "
                                "(all of z for box and grid, the error e for the others)",
    "critic.extrapolation.spread.dbar": "state: half-widths × (‖e‖² + d̄)/(1 + v₂‖e‖²) when set, else box",
    "critic.extrapolation.spread.v2": "state: v₂ of that spread",
    "critic.extrapolation.eta_c2": "the points' gain η_c2",
    "critic.extrapolation.resample": "new points at every logging time",
    "critic.extrapolation.forgetting": "β₂: Γ̇ gains η_c2·β₂·Γ (the points' own forgetting)",
    "actor.law": "modified (34) | vl2010 | staf (the StaF code's) | `module:Name`; its gains beside it",
    "actor.params": PARAMS_DOC,
    "actor.W0": "Ŵa(0), as the critic's; `{fit: …}` fits û to the LQR's policy (or the plugin's `control(z)`)",
    "probing.kind": "paper | sines | none | `module:Name`",
    "probing.params": PARAMS_DOC,
    "solver.method": "euler | rk4 | dopri5 (adaptive)",
    "solver.dt": "the fixed step of euler and rk4; dopri5's first step",
    "solver.rtol": "dopri5's relative tolerance",
    "solver.atol": "dopri5's absolute tolerance",
    "solver.max_step": "dopri5's largest step",
    "solver.min_step": "dopri5's smallest step (below it: diverged, step underflow)",
    "solver.blowup": "a plant or reference state entry above this: diverged",
    "solver.compile": "the compiled stepping loop: auto (for runs of ≥ 20 simulated member-seconds, or a cached "
                      "structure) | true | false (eager) | cached (a cached structure's loop, else eager: never "
                      "compiles; a bench's cells, whose structures compile beside the bench)",
    "solver.loop": "the compiled loop's body: auto (the cached one, else step from 200 member-seconds or 10,000 "
                   "state entries) | stage | step",
    "solver.compile_budget": "seconds a compile of the stepping loop (and of the samples' evaluation beside it) may "
                             "take; one still running then is stopped, "
                             "noted beside the cache (a larger budget tries again) and the run steps eagerly",
    "solver.dense_output": "true: samples between landed times (the probing switch-off, the checkpoint grid, the end) "
                           "from dopri5's 4th-order dense output, as SciPy's t_eval (repro: 28 % fewer evaluations, "
                           "interpolated several per call inside the compiled loop, no less time yet: "
                           "docs/PERFORMANCE.md); false: every sample a step's end. Samples that "
                           "change the right-hand side always land",
    "solver.step_size": "dopri5 batches: per_member (each member its own steps) | shared (one grid for all)",
    "compare.controllers": "the controllers `compare` runs beside the learner (built-in names, `module:Name`, or "
                           "{kind, params, label})",
    "compare.scales": "the gain multipliers each compared controller is tuned over",
    "logging.every": "simulated seconds between samples (TensorBoard's step is simulated milliseconds)",
    "logging.histograms": "weight histograms per run and member, evenly spaced over its samples (0: none)",
    "checkpoint.every": "simulated seconds between checkpoints (a run's, a sweep's or a bench's batches)",
    "checkpoint.seconds": "wall seconds at least between two checkpoints written on the way (the run still lands on "
                          "every checkpoint time, so its steps do not depend on it; the last one is always written "
                          "at the end or a stop; 0: every one)",
}


def _value(v) -> str:
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, dict) and not v:
        return "{}"
    return str(v).replace("'", "")


def _kind(key: Key) -> str:
    if key.kind == "choice":
        return " \\| ".join(key.choices)
    text = {"numbers": "number(s)", "numbers_or_mapping": "numbers or a mapping", "scalar": "number",
            "compile": "true \\| false \\| auto", "component": "name or `module:Name`"}.get(key.kind, key.kind)
    if key.bound:
        text += ", " + key.bound.replace("_", "-")
    if key.range:
        text += f", {key.range[0]}…{key.range[1]}"
    return text


def arg_docs(obj) -> dict[str, str]:
    """The ``Args:`` entries of a (Google-style) docstring, name → one line.

    Args:
        obj: a function or class (a class: its own docstring).
    """
    out, name, inside = {}, None, False
    for line in (inspect.getdoc(obj) or "").splitlines():
        if line.strip() in ("Args:", "Arguments:"):
            inside = True
            continue
        if inside:
            if line and not line.startswith(" "):
                break
            m = re.match(r"^    (\*{0,2}\w+)(?: \([^)]*\))?: (.*)$", line)
            if m:
                name = m.group(1)
                out[name] = m.group(2).strip()
            elif name and line.strip():
                out[name] += " " + line.strip()
    return out


def _component_rows(ckey: tuple, name: str, comp: Component) -> list[str]:
    docs = arg_docs(comp.factory)
    skip = CONTEXT.get(ckey, set()) | {"seed"}
    schema, per = comp.schema, set(comp.per_member)
    summary = (inspect.getdoc(comp.factory) or "").split("\n\n")[0].replace("\n", " ")
    lines = [f"### `{dotted(ckey)}: {name}`", "", summary, ""]
    params = {n: d for n, d in comp.parameters().items() if n not in skip}
    if not params:
        return lines + ["No parameters.", ""]
    lines += ["| parameter | default | check | meaning |", "|---|---|---|---|"]
    for n, default in params.items():
        check = _kind(schema[n]) if n in schema else "the component's own"
        shown = "required" if default is REQUIRED else _value(list(default) if isinstance(default, tuple) else default)
        member = " *(per member)*" if n in per else ""
        meaning = docs.get(n, "").replace("|", "\\|")
        lines.append(f"| `{n}` | {shown} | {check} | {meaning}{member} |")
    return lines + [""]


def reference() -> str:
    """``docs/CONFIG.md``: one table per top-level section, one row per key (no arguments)."""
    rows: dict[str, list] = {}
    for path, key in _leaves(SCHEMA):
        rows.setdefault(path[0] if len(path) > 1 else "", []).append((".".join(path), key))
    lines = ["# Config reference", "",
             "Generated from `mwmr_torch/core/config.py` (`SCHEMA`) and the registered components by "
             "`python -m mwmr_torch.engine.config_doc` — "
             "do not edit by hand; `tests/test_config_doc.py` checks that this file is the schema's.", "",
             "A config file overrides any subset of these keys; `--set key.path=value` overrides one (the value "
             "parsed as YAML). *per member*: members of a batched sweep may differ in the key (components add the "
             "keys they declare, e.g. mecanum3's `slip`).", "",
             "TensorBoard's step is simulated time in **milliseconds** (150000 = 150 s).", ""]
    for section, keys in rows.items():
        lines += [f"## {section or 'top level'}", "", "| key | default | kind | meaning |", "|---|---|---|---|"]
        for name, key in keys:
            member = " *(per member)*" if key.per_member else ""
            meaning = KEY_DOCS[name].replace("|", "\\|")
            lines.append(f"| `{name}` | {_value(key.default)} | {_kind(key)} | {meaning}{member} |")
        lines.append("")
    lines += ["# Components", "",
              "Each built-in's parameters, from the component itself: written in its section (`basis.degrees: [2]`) "
              "or in the section's `params` mapping, the same for a plugin (`module:Name`: its signature's names and "
              "defaults, its `schema`'s checks; docs/PLUGINS.md). A parameter set to null takes the component's "
              "default; one the component does not take is an error naming the closest one it does. The problem "
              "gives each component its sizes (`z_dim`, `error_dim`, `input_dim`, `dim`) and the run's `seed`.", ""]
    for ckey, registry in REGISTRIES.items():
        for name in sorted(registry.names()):
            lines += _component_rows(ckey, name, registry.resolve(name, dotted(ckey)))
    return "\n".join(lines)


if __name__ == "__main__":
    sys.stdout.write(reference())
