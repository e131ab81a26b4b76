"""The command line runs itself once with glibc's small-block cache enlarged (mwmr_torch/_allocator.py);
a program that imports mwmr_torch is left as it is."""
import json
import os
import subprocess
import sys

import pytest
from conftest import CONFIGS

from mwmr_torch._allocator import SWITCH, TUNABLE, is_cli, tunables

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
    return json.loads((run / "summary.json").read_text())["allocator"]


@glibc
@pytest.mark.parametrize("extra,expected", [({}, TUNABLE), ({SWITCH: "0"}, None),
                                            ({"GLIBC_TUNABLES": "glibc.malloc.tcache_count=7"}, "glibc.malloc.tcache_count=7"),
                                            ({"GLIBC_TUNABLES": "glibc.malloc.mxfast=64"}, "glibc.malloc.mxfast=64:" + TUNABLE)])
def test_a_run_from_the_command_line_steps_with_the_cache_and_says_so(tmp_path, extra, expected):
    env = {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", SWITCH)}
    assert _train(tmp_path, {**env, **extra}) == expected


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
