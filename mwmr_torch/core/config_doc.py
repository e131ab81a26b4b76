"""The config reference, generated from :data:`~mwmr_torch.core.config.SCHEMA`: every key's
default, kind, choices and bounds come from the schema itself, and its meaning from
:data:`KEY_DOCS` (one line per key, tested to cover the schema exactly). ``docs/CONFIG.md`` is
this module's output; ``tests/test_config_doc.py`` checks that it still is::

    python -m mwmr_torch.core.config_doc > docs/CONFIG.md
"""
from __future__ import annotations

import math
import sys

from .config import SCHEMA, Key, _leaves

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
    "plant.slip": "the slip factor ρ of mecanum3 (the simulated plant; the learner's nominal model has none)",
    "plant.params": "keyword arguments of the plant (mecanum3: any of Table I's `m, l, r, I_theta, I_phi, mu`)",
    "plant.A": "the linear plant's A (n × n)",
    "plant.B": "the linear plant's B (n × m)",
    "plant.x0": "the initial state (the plant's default when unset)",
    "task.kind": "tracking (the error system (10)–(13) of a reference) | regulation (to the origin)",
    "task.reference.kind": "harmonic (9) | `module:Name`",
    "task.reference.params": "keyword arguments of the reference",
    "task.reference.amplitude": "aᵢ of q_r,i = aᵢ cos(ωᵢt + φᵢ)",
    "task.reference.omega": "ωᵢ (rad/s)",
    "task.reference.phase": "φᵢ (rad)",
    "cost.Q": "state weight of (14): a scalar times I, a list for the diagonal, or a matrix",
    "cost.R": "input weight of (14), as Q",
    "cost.discount": "γ of (14)'s e^{−γt}",
    "cost.lambda_m.kind": "λ_M²(z): none | quadratic (κ‖e‖²; the same as Q + κI) | `module:Name` "
                          "(an nn.Module z → (B,), ≥ 0)",
    "cost.lambda_m.params": "keyword arguments of a `module:Name` λ_M²",
    "cost.lambda_m.k": "κ of the quadratic λ_M²",
    "basis.kind": "paper51 (the paper's 51 terms) | polynomial | mlp | quadratic_mlp | staf | rbf | `module:Name`",
    "basis.params": "keyword arguments of the basis (quadratic_mlp: `linear: true` adds x_r itself)",
    "basis.degrees": "polynomial: every monomial of these degrees",
    "basis.coords": "polynomial: the coordinates of z the monomials are of (default: all)",
    "basis.coefficient": "polynomial: every term's coefficient",
    "basis.exponents": "polynomial: explicit exponent rows instead of `degrees`",
    "basis.coefficients": "polynomial: one coefficient per explicit row",
    "basis.times.degrees": "polynomial: every term times each monomial of these degrees (0: the constant), "
                           "e.g. each e_ie_j times (1, x_r)",
    "basis.times.coords": "polynomial: the coordinates of those monomials",
    "basis.widths": "mlp: hidden-layer widths",
    "basis.size": "mlp, quadratic_mlp: number of features",
    "basis.activation": "mlp, quadratic_mlp: the hidden layers' activation",
    "basis.offsets": "staf: the offsets dᵢ of σᵢ = exp(xᵀ(x + ν(x)dᵢ)) − 1",
    "basis.dbar": "staf: d̄ of ν = (xᵀx + d̄)/(1 + v₂xᵀx)",
    "basis.v2": "staf: v₂ of ν",
    "basis.centres": "rbf: a list of centres, `{grid: k, box: b}` or `{random: K, box: b}`",
    "basis.width": "rbf: the Gaussians' width",
    "basis.normalized": "rbf: divide by the sum of the Gaussians",
    "basis.vanish": "rbf: product (‖z‖²·g: value and gradient 0 at 0) | subtract (g − g(0))",
    "basis.train.lr": "learning rate of the hidden layers on δ² (0: fixed, random features)",
    "basis.train.every": "simulated seconds between hidden-layer updates",
    "basis.train.optimizer": "the hidden layers' optimizer",
    "basis.train.steps": "optimizer steps per update",
    "critic.law": "normalized_ls (29) | gradient (VL2010) | staf (the StaF authors' code: `params` "
                  "{normalizer plain | gamma, gamma_points}) | `module:Name`",
    "critic.params": "keyword arguments of the critic's law",
    "critic.W0": "Ŵc(0): a number, a list of N, `{P: matrix}` (the weights of V₀ = eᵀPe; a least-squares fit "
                 "on bases without e_ie_j terms), `lqr` (the LQR's own P) or `{fit: lqr}` / `{fit: module:Name}` "
                 "(a fair start on any basis: fitted to the LQR's value, or a plugin policy's `value(z)`)",
    "critic.Gamma0": "Γ(0): a scalar times I, a diagonal or a matrix",
    "critic.eta_c": "ηc of (29)",
    "critic.beta": "β of (29) (forgetting, scaled by ηc)",
    "critic.nu": "ν of (29)'s normalizer 1 + νσᵀΓσ",
    "critic.gamma_bar": "Γ̄: Γ̇ stops while ‖Γ‖₂ > Γ̄ (inf: unbounded, as (29))",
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
    "actor.law": "modified (34) | vl2010 | staf (the StaF code's; `params.trajectory_sign`) | `module:Name`",
    "actor.params": "keyword arguments of the actor's law",
    "actor.W0": "Ŵa(0), as the critic's; `{fit: …}` fits û to the LQR's policy (or the plugin's `control(z)`)",
    "actor.eta_a1": "ηa1 of (34)",
    "actor.eta_a2": "ηa2 of (34)",
    "actor.eta_a": "ηa of (34)",
    "probing.kind": "paper | sines | none | `module:Name`",
    "probing.params": "keyword arguments of the probing noise",
    "probing.scale": "a factor on the probing noise",
    "probing.until": "switch-off time (s; a logging time is landed on it)",
    "probing.channels": "same | shifted (each input the signal `shift` s later)",
    "probing.shift": "seconds between inputs with `channels: shifted`",
    "probing.amplitudes": "sines: amplitudes",
    "probing.frequencies": "sines: frequencies (rad/s)",
    "probing.phases": "sines: phases",
    "probing.decay": "sines: e^{−decay·t} envelope",
    "solver.method": "euler | rk4 | dopri5 (adaptive)",
    "solver.dt": "the fixed step of euler and rk4; dopri5's first step",
    "solver.rtol": "dopri5's relative tolerance",
    "solver.atol": "dopri5's absolute tolerance",
    "solver.max_step": "dopri5's largest step",
    "solver.min_step": "dopri5's smallest step (below it: diverged, step underflow)",
    "solver.blowup": "a plant or reference state entry above this: diverged",
    "solver.compile": "the compiled stepping loop: auto (for runs of ≥ 20 simulated member-seconds, or a cached "
                      "structure) | true | false (eager)",
    "solver.loop": "the compiled loop's body: auto (the cached one, else step from 200 member-seconds or 10,000 "
                   "state entries) | stage | step",
    "solver.compile_budget": "seconds a compile of the stepping loop (and of the samples' evaluation beside it) may "
                             "take; one still running then is stopped, "
                             "noted beside the cache (a larger budget tries again) and the run steps eagerly",
    "solver.dense_output": "true: samples between landed times (the probing switch-off, the checkpoint grid, the end) "
                           "from dopri5's 4th-order dense output, as SciPy's t_eval (repro: 28 % fewer evaluations, "
                           "no less time yet: docs/PERFORMANCE.md); false: every sample a step's end. Samples that "
                           "change the right-hand side always land",
    "solver.step_size": "dopri5 batches: per_member (each member its own steps) | shared (one grid for all)",
    "compare.controllers": "the controllers `compare` runs beside the learner (built-in names, `module:Name`, or "
                           "{kind, params, label})",
    "compare.scales": "the gain multipliers each compared controller is tuned over",
    "logging.every": "simulated seconds between samples (TensorBoard's step is simulated milliseconds)",
    "logging.histograms": "weight histograms per run and member, evenly spaced over its samples (0: none)",
    "checkpoint.every": "simulated seconds between checkpoints (a run's, a sweep's or a bench's batches)",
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


def reference() -> str:
    """``docs/CONFIG.md``: one table per top-level section, one row per key (no arguments)."""
    rows: dict[str, list] = {}
    for path, key in _leaves(SCHEMA):
        rows.setdefault(path[0] if len(path) > 1 else "", []).append((".".join(path), key))
    lines = ["# Config reference", "",
             "Generated from `mwmr_torch/core/config.py` (`SCHEMA`) by `python -m mwmr_torch.core.config_doc` — "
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
    return "\n".join(lines)


if __name__ == "__main__":
    sys.stdout.write(reference())
