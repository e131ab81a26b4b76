"""The compiled stepping loop: logging intervals in one call (a window of them through the whole step
of a batch of one), no Python per step.

A :class:`SteppingLoop` (:mod:`.program`) is exported (``torch.export``) and compiled ahead of
time by AOTInductor into a package (a shared library, :mod:`.build`) that is cached on disk,
keyed by the problem's *structure* (:mod:`.cache`): tensor values (weights, slips, gains,
extrapolation points) and the tolerances are inputs, so one compiled loop serves every slip,
gain, tolerance and seed of a structure, and loading it (:mod:`.runtime`) costs milliseconds.
A new structure whose exported program was compiled before (after an edit of a source file)
takes that program's package (:mod:`.program_cache`) instead of compiling it again.
:mod:`.policy` decides whether a run steps compiled or eagerly, and through which body;
:mod:`.background` compiles beside a run that starts eagerly; :mod:`.evaluation` compiles the
samples' evaluation where samples change the right-hand side.

The modules, in the order a run meets them: policy → cache → build (program, program_cache) → runtime.
"""
from .background import PendingLoop
from .build import LAST_REASON, NOTICE, compile_all, compiled_loop
from .cache import cache_dir, cache_root, structure_key, structure_parts, what_is_new
from .evaluation import CompiledEvaluation, evaluation_for
from .policy import (
                     AUTO_COMPILE_AFTER,
                     STEP_LOOP_AFTER,
                     STEP_LOOP_STATE,
                     changeover,
                     compiling_beside,
                     loop_for,
                     loop_report,
                     samples_per_call,
)
from .program import EvaluationProgram, SteppingLoop, dynamic_sizes, evaluation_fields, rhs_tensors
from .runtime import CompiledLoop, Package, member_step

__all__ = ["AUTO_COMPILE_AFTER", "LAST_REASON", "NOTICE", "STEP_LOOP_AFTER", "STEP_LOOP_STATE", "CompiledEvaluation",
           "CompiledLoop", "EvaluationProgram", "Package", "PendingLoop", "SteppingLoop", "cache_dir", "cache_root",
           "changeover", "compile_all", "compiled_loop", "compiling_beside", "dynamic_sizes", "evaluation_fields",
           "evaluation_for", "loop_for", "loop_report", "member_step", "rhs_tensors", "samples_per_call", "structure_key",
           "structure_parts", "what_is_new"]
