"""Packages kept by the exported *program* they compile, not by the structure that produced it.

The structure key (:mod:`.cache`) hashes, among the rest, every source file of this package:
it is cheap to compute before any export and never wrong, but an edit of any file (a
docstring, the CLI) makes every structure new. The exported program is the compiler's whole
input: where two structures export the same program (the same aten graphs over inputs of the
same shapes, dtypes and dynamic dimensions, the same constants, the same compiler options), the
package of one serves the other. A structure-key miss therefore exports (seconds), hashes the
program (:func:`program_key`) and takes a package of that program where one is kept
(:func:`reuse`) instead of compiling again (tens of seconds); a new package is kept for later
(:func:`keep`).

The folder is ``$MWMR_TORCH_PROGRAM_CACHE`` (default ``$MWMR_TORCH_CACHE/programs``; ``off``: none),
so that caches that differ (a test suite's per-test ones, say) can share it. Deleting it is safe.
"""
from __future__ import annotations

import hashlib
import os
import platform
import shutil
import sys
from pathlib import Path

import torch

from .cache import cache_root

#: values of ``$MWMR_TORCH_PROGRAM_CACHE`` that turn the program cache off
OFF = ("off", "0", "false", "no", "none")


def program_dir() -> Path | None:
    """Where packages are kept by their program (``$MWMR_TORCH_PROGRAM_CACHE``, default
    ``$MWMR_TORCH_CACHE/programs``), or None where it is turned off; no arguments."""
    folder = os.environ.get("MWMR_TORCH_PROGRAM_CACHE")
    if folder is None or not folder.strip():
        return cache_root() / "programs"
    return None if folder.strip().lower() in OFF else Path(folder)


def _value(v) -> tuple:
    """What a node's value contributes: a tensor's shape, stride, dtype and device (symbolic
    sizes by name), else its repr."""
    if isinstance(v, torch.Tensor):
        return ("tensor", tuple(str(s) for s in v.shape), tuple(str(s) for s in v.stride()), str(v.dtype), str(v.device))
    if isinstance(v, (list, tuple)):
        return tuple(_value(u) for u in v)
    return ("value", repr(v))


def program_key(exported: torch.export.ExportedProgram, options: dict) -> str:
    """A hash of everything AOTInductor compiles from ``exported``: each graph's code (the
    while-loop's bodies included) and every node's value (shapes, strides, dtypes, devices;
    dynamic sizes by symbol), the range of each dynamic size, the graph signature and the
    inputs' and outputs' tree structure, the constants' and state's values, the compiler
    ``options``, the versions of torch and Python, the machine and its vector instructions (an
    accelerator's model too).

    Args:
        exported: the exported program.
        options: the Inductor options it is compiled with.
    """
    h = hashlib.sha256()

    def add(*parts):
        h.update(repr(parts).encode())
        h.update(b"\0")

    # the vector instructions too: the kernels are compiled for this CPU's (a cache in a home shared
    # across machines must not hand AVX-512 code to an AVX2 machine)
    add(torch.__version__, torch.version.git_version, sys.version_info[:3], platform.machine(),
        torch.backends.cpu.get_cpu_capability(), sorted(options.items()))
    devices = set()
    for name, gm in exported.graph_module.named_modules():
        if isinstance(gm, torch.fx.GraphModule):
            add("graph", name, gm.code)
            for node in gm.graph.nodes:
                val = node.meta.get("val")
                add(node.name, _value(val))
                if isinstance(val, torch.Tensor):
                    devices.add(val.device.type)
    add(str(exported.graph_signature), sorted((str(k), str(v)) for k, v in exported.range_constraints.items()),
        str(exported.call_spec))
    for name, v in sorted({**exported.state_dict, **exported.constants}.items()):
        if isinstance(v, torch.Tensor):
            add(name, _value(v))
            h.update(v.detach().cpu().contiguous().numpy().tobytes() if v.dtype != torch.bfloat16 else
                     v.detach().cpu().float().contiguous().numpy().tobytes())
        else:
            add(name, repr(v))
    if "cuda" in devices and torch.cuda.is_available():
        add(torch.cuda.get_device_name(), torch.cuda.get_device_capability(), torch.version.cuda)
    return h.hexdigest()[:24]


def reuse(key: str, target: Path) -> bool:
    """Put the kept package of program ``key`` at ``target`` (through a temporary file beside
    it: a package on disk is always whole); whether one was kept.

    Args:
        key: the :func:`program_key`.
        target: the structure's package path.
    """
    folder = program_dir()
    kept = None if folder is None else folder / f"{key}.pt2"
    if kept is None or not kept.exists():
        return False
    try:
        os.utime(kept)  # used: the last to go (:func:`keep` removes the least recently used)
    except OSError:
        pass
    return _place(kept, target)


def keep(key: str, package: Path) -> None:
    """Keep ``package`` as the package of program ``key`` (no error where it cannot be kept).

    Args:
        key: the :func:`program_key`.
        package: the package just compiled.
    """
    folder = program_dir()
    if folder is None:
        return
    try:
        folder.mkdir(parents=True, exist_ok=True)
        _place(package, folder / f"{key}.pt2")
        kept = sorted((q for q in folder.glob("*.pt2") if ".link." not in q.name),  # not another's being placed
                      key=lambda q: q.stat().st_mtime)
        for old in kept[:max(len(kept) - KEEP_AT_MOST, 0)]:
            old.unlink(missing_ok=True)
    except OSError:
        pass


#: packages the program cache keeps (2-8 MB each); beyond, the least recently used go
KEEP_AT_MOST = 200


def forget(key: str) -> None:
    """Remove the kept package of program ``key`` (one that did not load).

    Args:
        key: the :func:`program_key`.
    """
    folder = program_dir()
    if folder is not None:
        (folder / f"{key}.pt2").unlink(missing_ok=True)


def _place(source: Path, target: Path) -> bool:
    """A link to ``source`` (a copy across file systems) moved into place at ``target``."""
    tmp = target.with_name(f"{target.stem}.{os.getpid()}.link.pt2")
    try:
        tmp.unlink(missing_ok=True)
        try:
            os.link(source, tmp)  # packages are replaced, never written in place: a shared inode is safe
        except OSError:
            shutil.copyfile(source, tmp)
        os.replace(tmp, target)
        return True
    except OSError:
        return False
    finally:
        tmp.unlink(missing_ok=True)
