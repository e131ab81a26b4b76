"""The program cache (mwmr_torch.solvers.compiled.program_cache): a package is kept by the
exported program it compiles; the key tells apart every change that changes what AOTInductor
compiles, and nothing else."""
from __future__ import annotations

import pytest
import torch
from torch import nn

from mwmr_torch.solvers.compiled import program_cache


class Affine(nn.Module):
    def __init__(self, scale: float = 2.0, shift: float = 0.5):
        super().__init__()
        self.shift = torch.tensor(shift)  # a tensor held outside buffers: a constant of the program
        self.scale = scale  # a Python float: in the graph's code

    def forward(self, x, w):
        return torch.tanh(x @ w) * self.scale + self.shift


def key(m=None, x=None, w=None, dynamic=None, options=None):
    m = Affine() if m is None else m
    x = torch.ones(3, 4, dtype=torch.float64) if x is None else x
    w = torch.ones(4, 2, dtype=torch.float64) if w is None else w
    exported = torch.export.export(m, (x, w), strict=True, dynamic_shapes=dynamic)
    return program_cache.program_key(exported, {"cpp.threads": 1} if options is None else options)


def test_the_same_program_has_the_same_key_whatever_the_input_values():
    assert key() == key(x=torch.randn(3, 4, dtype=torch.float64), w=torch.zeros(4, 2, dtype=torch.float64))


@pytest.mark.parametrize("change", ["constant", "python float", "shape", "dtype", "dynamic", "options", "op"])
def test_each_change_of_what_is_compiled_changes_the_key(change):
    other = {
        "constant": dict(m=Affine(shift=0.25)),
        "python float": dict(m=Affine(scale=3.0)),
        "shape": dict(x=torch.ones(5, 4, dtype=torch.float64)),
        "dtype": dict(x=torch.ones(3, 4, dtype=torch.float32), w=torch.ones(4, 2, dtype=torch.float32)),
        "dynamic": dict(dynamic=({0: torch.export.Dim("rows", min=2, max=64)}, None)),
        "options": dict(options={}),
        "op": dict(m=type("Sine", (Affine,), {"forward": lambda s, x, w: torch.sin(x @ w) * s.scale + s.shift})()),
    }[change]
    assert key(**other) != key()


def test_the_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path / "c"))
    monkeypatch.delenv("MWMR_TORCH_PROGRAM_CACHE")
    assert program_cache.program_dir() == tmp_path / "c" / "programs"
    monkeypatch.setenv("MWMR_TORCH_PROGRAM_CACHE", str(tmp_path / "p"))
    assert program_cache.program_dir() == tmp_path / "p"
    for off in ("off", "0", "none"):
        monkeypatch.setenv("MWMR_TORCH_PROGRAM_CACHE", off)
        assert program_cache.program_dir() is None
        assert not program_cache.reuse("0" * 24, tmp_path / "x.pt2")


def test_a_kept_package_is_placed_whole_and_forgotten_on_request(monkeypatch, tmp_path):
    monkeypatch.setenv("MWMR_TORCH_PROGRAM_CACHE", str(tmp_path / "p"))
    package = tmp_path / "built.pt2"
    package.write_bytes(b"package bytes")
    k = "a" * 24
    assert not program_cache.reuse(k, tmp_path / "target.pt2")
    program_cache.keep(k, package)
    assert program_cache.reuse(k, tmp_path / "target.pt2")
    assert (tmp_path / "target.pt2").read_bytes() == b"package bytes"
    assert sorted(q.name for q in tmp_path.iterdir()) == ["built.pt2", "p", "target.pt2"]  # no temporary left
    program_cache.forget(k)
    assert not program_cache.reuse(k, tmp_path / "again.pt2") and not (tmp_path / "again.pt2").exists()


def test_beyond_its_size_the_least_recently_used_package_goes(monkeypatch, tmp_path):
    import os

    monkeypatch.setenv("MWMR_TORCH_PROGRAM_CACHE", str(tmp_path / "p"))
    monkeypatch.setattr(program_cache, "KEEP_AT_MOST", 2)
    for k in ("a" * 24, "b" * 24, "c" * 24):
        (tmp_path / f"{k}.built.pt2").write_bytes(k.encode())  # a package of its own each (not one inode)
    for i, k in enumerate(("a" * 24, "b" * 24)):
        program_cache.keep(k, tmp_path / f"{k}.built.pt2")
        os.utime(tmp_path / "p" / f"{k}.pt2", (1000.0 + i, 1000.0 + i))  # kept in this order, long ago
    assert program_cache.reuse("a" * 24, tmp_path / "t.pt2")  # used now: "b" is the least recently used
    program_cache.keep("c" * 24, tmp_path / f"{'c' * 24}.built.pt2")
    assert sorted(q.stem for q in (tmp_path / "p").iterdir()) == ["a" * 24, "c" * 24]


def test_another_cpus_vector_instructions_change_the_key(monkeypatch):
    here = key()
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "ANOTHER_CPU")
    assert key() != here
