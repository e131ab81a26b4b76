"""The command line runs itself once with glibc's small-block cache enlarged and, on an AMD processor,
MKL's AVX2 kernels (mwmr_torch/_launch.py); a program that imports mwmr_torch is left as it is."""
import ctypes
import json
import os
import shutil
import subprocess
import sys

import pytest
from conftest import CONFIGS

from mwmr_torch._launch import (
    MKL_SHIM,
    MKL_SWITCH,
    SERVER_SWITCH,
    SWITCH,
    TUNABLE,
    command_args,
    is_amd,
    is_cli,
    mkl_shim,
    preloads,
    tunables,
    wants_worker_server,
)

glibc = pytest.mark.skipif(not sys.platform.startswith("linux") or not os.confstr("CS_GNU_LIBC_VERSION").startswith("glibc"),
                           reason="glibc's tunables only")


@pytest.mark.parametrize("argv,expected", [
    (["/venv/bin/python", "/venv/bin/mwmr-torch", "train", "c.yaml"], True),
    (["python", "-m", "mwmr_torch.cli", "sweep", "s.yaml"], True),
    (["python", "-X", "faulthandler", "-m", "mwmr_torch.cli"], True),
    (["python", "script.py", "mwmr-torch"], False),
    (["python", "-m", "pytest", "tests"], False),
    (["python", "-c", "import mwmr_torch"], False),
    (["python"], False),
])
def test_only_the_command_line_is_recognized(argv, expected):
    assert is_cli(argv) is expected


def test_tunables_are_added_to_and_a_set_count_is_kept():
    assert tunables(None) == tunables("") == TUNABLE
    assert tunables("glibc.malloc.mxfast=0") == "glibc.malloc.mxfast=0:" + TUNABLE
    assert tunables("glibc.malloc.tcache_count=7") is None


def _train(tmp_path, env):
    r = subprocess.run([sys.executable, "-m", "mwmr_torch.cli", "train", str(CONFIGS / "vl2010_nonlinear.yaml"),
                        "--set", "duration=0.1", "--set", "solver.compile=false", "--out", str(tmp_path), "--no-progress"],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    (run,) = tmp_path.iterdir()
    summary = json.loads((run / "summary.json").read_text())
    return summary["allocator"], summary["mkl_shim"]


@glibc
@pytest.mark.parametrize("extra,expected", [({}, TUNABLE), ({SWITCH: "0"}, None),
                                            ({"GLIBC_TUNABLES": "glibc.malloc.tcache_count=7"}, "glibc.malloc.tcache_count=7"),
                                            ({"GLIBC_TUNABLES": "glibc.malloc.mxfast=64"}, "glibc.malloc.mxfast=64:" + TUNABLE)])
def test_a_run_from_the_command_line_steps_with_the_cache_and_says_so(tmp_path, extra, expected):
    env = {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", SWITCH)}
    assert _train(tmp_path, {**env, **extra})[0] == expected


@glibc
def test_bad_input_still_gets_one_line_and_exit_2_and_a_library_import_is_left_alone(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", SWITCH)}
    r = subprocess.run([sys.executable, "-m", "mwmr_torch.cli", "train", str(tmp_path / "missing.yaml")],
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    code = "import os, mwmr_torch; print(os.environ.get('GLIBC_TUNABLES'), os.getpid())"
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=env)
    out, _ = p.communicate(timeout=120)
    assert out.split() == ["None", str(p.pid)]


@pytest.mark.parametrize("cpuinfo,expected", [
    ("processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 23\n", True),
    ("processor\t: 0\nvendor_id\t: GenuineIntel\n", False),
    ("processor\t: 0\n", False),
])
def test_only_an_amd_processor_is_recognized(cpuinfo, expected):
    linux_x86 = sys.platform.startswith("linux") and os.uname().machine == "x86_64"
    assert is_amd(cpuinfo) is (expected and linux_x86)


def test_the_library_is_added_to_the_preloads_once():
    assert preloads(None, "/c/" + MKL_SHIM) == preloads("", "/c/" + MKL_SHIM) == "/c/" + MKL_SHIM
    assert preloads("/x/libjemalloc.so", "/c/" + MKL_SHIM) == "/x/libjemalloc.so /c/" + MKL_SHIM
    assert preloads("/x/a.so:/d/" + MKL_SHIM, "/c/" + MKL_SHIM) is None


cc = pytest.mark.skipif(shutil.which(os.environ.get("CC") or "cc") is None and shutil.which("gcc") is None,
                        reason="needs a C compiler")


@cc
def test_the_library_is_built_once_and_says_intel(tmp_path):
    path = mkl_shim(str(tmp_path))
    assert path == str(tmp_path / MKL_SHIM) and os.path.isfile(path)
    assert sorted(os.listdir(tmp_path)) == [MKL_SHIM]  # the build's scratch folder is gone
    mtime = os.stat(path).st_mtime_ns
    assert mkl_shim(str(tmp_path)) == path and os.stat(path).st_mtime_ns == mtime  # kept, not rebuilt
    assert ctypes.CDLL(path).mkl_serv_intel_cpu_true() == 1


GEMM = ("import ctypes, os, torch; torch.set_num_threads(1); g = torch.Generator().manual_seed(0); "
        "a = torch.randn(31, 147, dtype=torch.float64, generator=g); "
        "b = torch.randn(147, 147, dtype=torch.float64, generator=g); "
        "lib = ctypes.CDLL(os.path.join(os.path.dirname(torch.__file__), 'lib', 'libtorch_cpu.so')); "
        "branch = getattr(lib, 'mkl_serv_cbwr_get_auto_branch', None); "
        "print(branch() if branch else -1, repr((a @ b).norm().item()))")


def _gemm(env):
    """MKL's automatic code branch (-1 where torch's BLAS is not MKL) and a product's norm, in a
    process started with ``env``."""
    r = subprocess.run([sys.executable, "-c", GEMM], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    branch, norm = r.stdout.split()
    return int(branch), float(norm)


amd = pytest.mark.skipif(not is_amd(), reason="MKL picks its own kernels on an Intel processor")


@amd
@cc
@glibc
def test_on_amd_mkl_takes_its_avx2_branch_with_the_library_and_the_products_agree(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", MKL_SWITCH)}
    branch, plain = _gemm(env)
    if branch == -1:
        pytest.skip("torch's BLAS is not MKL")
    assert branch == 2  # MKL_CBWR_COMPATIBLE: MKL's own choice on AMD, what the library is for
    branch_shim, with_shim = _gemm({**env, "LD_PRELOAD": mkl_shim(str(tmp_path))})
    assert branch_shim == 10  # MKL_CBWR_AVX2
    assert with_shim == pytest.approx(plain, rel=1e-12)  # other kernels, other rounding: the same product
    (tmp_path / "on").mkdir(), (tmp_path / "off").mkdir()
    assert _train(tmp_path / "on", env)[1].endswith(MKL_SHIM)
    assert _train(tmp_path / "off", {**env, MKL_SWITCH: "0"})[1] is None


@pytest.mark.parametrize("argv,args", [
    (["/venv/bin/python", "/venv/bin/mwmr-torch", "sweep", "s.yaml"], ["sweep", "s.yaml"]),
    (["python", "-X", "faulthandler", "-m", "mwmr_torch.cli", "bench", "b.yaml", "--resume"], ["bench", "b.yaml", "--resume"]),
    (["python", "-m", "pytest", "tests"], []),
])
def test_the_commands_arguments_are_read_from_either_form_of_the_command_line(argv, args):
    assert command_args(argv) == args


@pytest.mark.parametrize("args,env,cores,expected", [
    (["sweep", "s.yaml"], {}, 2, True),
    (["bench", "b.yaml", "--out", "o"], {}, 16, True),
    (["sweep", "s.yaml"], {}, 1, False),                                   # one core: one worker, no pool
    (["sweep", "s.yaml"], {"MWMR_TORCH_WORKERS": "1"}, 16, False),
    (["sweep", "s.yaml"], {"MWMR_TORCH_WORKERS": "3"}, 1, True),
    (["sweep", "s.yaml"], {SERVER_SWITCH: "0"}, 2, False),
    (["sweep", "s.yaml", "--backend", "ray"], {}, 2, False),                # Ray's workers
    (["sweep", "s.yaml", "--backend=ray"], {}, 2, False),
    (["bench", "b.yaml", "--backend", "local"], {}, 2, True),
    (["sweep", "--help"], {}, 2, False),
    (["train", "c.yaml"], {}, 2, False),
    ([], {}, 2, False),
])
def test_only_a_sweep_or_bench_on_several_local_workers_starts_the_workers_server(args, env, cores, expected):
    assert wants_worker_server(args, env, cores) is (expected and sys.platform.startswith("linux"))


def _processes_marked(mark: str) -> list[int]:
    """The processes whose environment holds ``MARK=mark`` (this test's children and theirs)."""
    found = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/environ", "rb") as fh:
                    if f"MWMR_TEST_MARK={mark}".encode() in fh.read().split(b"\0"):
                        found.append(int(d))
            except OSError:
                pass
    return found


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the fork server: Linux")
def test_a_sweeps_workers_are_forked_from_the_server_give_the_spawned_ones_rows_and_leave_nothing_behind(tmp_path):
    """A sweep of two batches on two workers from the command line: forked from the server the
    command started (its log says so), the same rows as spawned workers (``MWMR_TORCH_FORKSERVER=0``),
    and no process of the command left once it has exited; bad input: one line, nothing left."""
    import csv

    from test_sweep import RAY_SWEEP

    (tmp_path / "sweep.yaml").write_text(RAY_SWEEP.format(base=CONFIGS / "vl2010_nonlinear.yaml"))
    got = {}
    for switch in ("1", "0"):
        mark = f"{tmp_path.name}-{switch}"
        env = dict(os.environ, MWMR_TORCH_WORKERS="2", MWMR_TEST_MARK=mark, **{SERVER_SWITCH: switch})
        out = tmp_path / f"out{switch}"
        r = subprocess.run([sys.executable, "-m", "mwmr_torch.cli", "sweep", str(tmp_path / "sweep.yaml"), "--out", str(out),
                            "--no-progress"], capture_output=True, text=True, env=env, timeout=600)
        assert r.returncode == 0, r.stderr
        forked = "2 group(s) on 2 worker processes (forked from the command's server)" in r.stderr
        assert forked is (switch == "1"), r.stderr
        assert "2 group(s) on 2 worker processes" in r.stderr
        assert _processes_marked(mark) == []
        (folder,) = out.iterdir()
        with open(folder / "sweep.csv") as fh:
            got[switch] = list(csv.DictReader(fh))
    assert len(got["1"]) == 4
    for a, b in zip(got["1"], got["0"]):
        assert a["status"] == b["status"] == "completed"
        assert float(a["cost"]) == float(b["cost"]) and a["nfev"] == b["nfev"]
    mark = f"{tmp_path.name}-bad"
    r = subprocess.run([sys.executable, "-m", "mwmr_torch.cli", "sweep", str(tmp_path / "missing.yaml")], capture_output=True,
                       text=True, env=dict(os.environ, MWMR_TORCH_WORKERS="2", MWMR_TEST_MARK=mark), timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
    assert _processes_marked(mark) == []
