"""What the command line's process needs before torch loads: glibc's small-block cache, and
MKL's vector kernels on AMD processors.

**The allocator.** Every iteration of a compiled loop makes and frees a few hundred small
tensor handles and buffers (AOTInductor's C shim: a handle per carried and per passed tensor,
in the loop's condition and again in its body). glibc keeps 7 freed blocks of each size in its
per-thread cache; the rest go to its bins, and the next large request consolidates them: on
the main job (configs/repro_rho_pos.yaml, whole-step loop, one thread) malloc and free were a
third of the stepping. With 1,000 blocks a size the stepping takes 24–27 µs an evaluation
instead of 31–52 µs (docs/PERFORMANCE.md). ``MWMR_TORCH_TCACHE=0`` keeps glibc's default; a
``GLIBC_TUNABLES`` that already names ``tcache_count`` is left alone.

**MKL on AMD.** torch's x86 wheels carry Intel's MKL, which picks its code branch by asking
whether the processor is Intel's (``mkl_serv_intel_cpu_true``); on an AMD processor it answers
no and MKL takes its "compatible" branch (its default library's dgemm, a Zen kernel but
generic blocking), though the processor has AVX2 and FMA. On this project's machines (AMD
EPYC, Zen 2) that made the research configs' two GEMMs a stage 1.6–1.7× slower than NumPy's
OpenBLAS on the same shapes (31 × 147 × 147: ~95 µs against ~57 µs with the library below).
PyTorch's maintainers give the remedy (pytorch/builder #1245): preload a library whose
``mkl_serv_intel_cpu_true`` returns 1, and MKL takes its AVX2 branch (its automatic branch
then reads 10, ``MKL_CBWR_AVX2``, instead of 2, ``MKL_CBWR_COMPATIBLE``). The command line
does that on Linux x86-64 where ``/proc/cpuinfo`` names AuthenticAMD: the one-line library is
built once with the C compiler (the one AOTInductor needs) into ``$MWMR_TORCH_CACHE/mkl/`` and
put in ``LD_PRELOAD``, which the sweeps' and the benches' worker processes inherit.
``MWMR_TORCH_MKL_SHIM=0`` keeps MKL's own choice; without a compiler, or elsewhere, nothing
changes. The kernels differ in their order of summation, so results move at the rounding level (docs/PERFORMANCE.md).

**The workers' server.** A sweep's and a bench's batches run on worker processes, and a
spawned worker imports torch and the package before its first step (~2 s here, on the path to
the end of every sweep: its batches wait for it). For those commands, where the machine has
two cores or more, the command line starts multiprocessing's fork server first thing, before
torch loads: the server imports the package on another core while this process does, and each
worker is then forked from it, ready at once (:func:`worker_server`; the jobs' module picks the
start method). ``MWMR_TORCH_FORKSERVER=0`` spawns them as before.

glibc reads its tunables and the loader its preloads only when a process starts, so the
command line runs itself again once, with both set, before torch is imported (a bare
interpreter start, ~30 ms). A Python program that imports mwmr_torch is left as it is: start
it with ``GLIBC_TUNABLES=glibc.malloc.tcache_count=1000`` and, on AMD,
``LD_PRELOAD=~/.cache/mwmr_torch/mkl/libmwmr_mkl_avx2.so`` (there after any ``mwmr-torch``
command) for the same effect.
"""
from __future__ import annotations

import os
import platform
import shutil
import subprocess
import sys
import tempfile

TUNABLE = "glibc.malloc.tcache_count=1000"
#: the variable that turns the cache off (``0``)
SWITCH = "MWMR_TORCH_TCACHE"
#: the variable that turns the MKL library off (``0``)
MKL_SWITCH = "MWMR_TORCH_MKL_SHIM"
#: the library's file name, and its whole source
MKL_SHIM = "libmwmr_mkl_avx2.so"
MKL_SOURCE = "int mkl_serv_intel_cpu_true(void) { return 1; }\n"


def cache_root() -> str:
    """The project's cache: ``$MWMR_TORCH_CACHE`` (default ``~/.cache/mwmr_torch``); no arguments."""
    return os.environ.get("MWMR_TORCH_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "mwmr_torch")


def _cli_args(argv: list[str]) -> list[str] | None:
    """The arguments after the ``mwmr-torch`` script or ``-m mwmr_torch.cli`` in the
    interpreter's command line ``argv``; None where it runs neither."""
    if len(argv) > 1 and os.path.basename(argv[1]) == "mwmr-torch":
        return argv[2:]
    for i, (a, b) in enumerate(zip(argv[1:], argv[2:])):
        if a == "-m" and b == "mwmr_torch.cli":
            return argv[i + 3:]
    return None


def is_cli(argv: list[str]) -> bool:
    """Whether the interpreter's command line ``argv`` (``sys.orig_argv``) runs mwmr-torch's
    command line: the ``mwmr-torch`` script or ``python -m mwmr_torch.cli``."""
    return _cli_args(argv) is not None


def usable_cores() -> int:
    """The cores this process may use (its affinity; the machine's where there is none); no
    arguments."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not Linux
        return max(1, os.cpu_count() or 1)


def tunables(current: str | None) -> str | None:
    """``GLIBC_TUNABLES`` with :data:`TUNABLE` added, or None where it needs nothing (it names
    the cache's count already).

    Args:
        current: the variable's value now (None where unset).
    """
    if current and "tcache_count" in current:
        return None
    return f"{current}:{TUNABLE}" if current else TUNABLE


def is_amd(cpuinfo: str | None = None) -> bool:
    """Whether this is an AMD x86-64 processor under Linux (where MKL takes its generic kernels).

    Args:
        cpuinfo: the text of ``/proc/cpuinfo`` (read from the file where None).
    """
    if not sys.platform.startswith("linux") or platform.machine() not in ("x86_64", "AMD64"):
        return False
    if cpuinfo is None:
        try:
            with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
                cpuinfo = f.read(4096)
        except OSError:
            return False
    return any(line.startswith("vendor_id") and line.split(":", 1)[-1].strip() == "AuthenticAMD"
               for line in cpuinfo.splitlines())


def mkl_shim(folder: str | None = None) -> str | None:
    """The path of the MKL library (:data:`MKL_SOURCE`), built into ``folder`` first where it is
    not there; None where no C compiler builds it.

    Args:
        folder: where it is kept (default ``$MWMR_TORCH_CACHE/mkl``).
    """
    folder = folder or os.path.join(cache_root(), "mkl")
    path = os.path.join(folder, MKL_SHIM)
    if os.path.isfile(path):
        return path
    cc = shutil.which(os.environ.get("CC") or "cc") or shutil.which("gcc")
    if cc is None:
        return None
    try:
        os.makedirs(folder, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=folder) as tmp:
            src, out = os.path.join(tmp, "shim.c"), os.path.join(tmp, MKL_SHIM)
            with open(src, "w", encoding="ascii") as f:
                f.write(MKL_SOURCE)
            done = subprocess.run([cc, "-shared", "-fPIC", "-O2", "-o", out, src], capture_output=True, timeout=60)
            if done.returncode != 0 or not os.path.isfile(out):
                return None
            os.replace(out, path)  # whole or absent: a process beside this one finds the one or the other
    except (OSError, subprocess.SubprocessError):
        return None
    return path


def preloaded(current: str | None) -> str | None:
    """The MKL library's path in an ``LD_PRELOAD`` value, or None where it names none.

    Args:
        current: the variable's value (None where unset).
    """
    names = (current or "").replace(":", " ").split()
    return next((n for n in names if os.path.basename(n) == MKL_SHIM), None)


def preloads(current: str | None, shim: str) -> str | None:
    """``LD_PRELOAD`` with ``shim`` added, or None where it is there already.

    Args:
        current: the variable's value now (None where unset).
        shim: the library's path.
    """
    if preloaded(current) is not None:
        return None
    return f"{current} {shim}" if current else shim


#: the variable that turns the workers' server off (``0``), and the one that sets how many
#: workers a sweep or bench has (read with its checks by ``core.threads.local_workers``)
SERVER_SWITCH, WORKERS_ENV = "MWMR_TORCH_FORKSERVER", "MWMR_TORCH_WORKERS"
#: the commands whose batches run on worker processes, and the module the server imports for them
POOLED, SERVED = ("sweep", "bench"), "mwmr_torch.apps.jobs"
_SERVER = [False]  # whether this process started the server (worker_server)


def launch_environment(env: dict[str, str]) -> dict[str, str]:
    """The variables to add to ``env`` for the command line (empty where it has them all).

    Args:
        env: the process's environment.
    """
    new = {}
    try:
        glibc = sys.platform.startswith("linux") and os.confstr("CS_GNU_LIBC_VERSION").startswith("glibc")
    except (ValueError, OSError):
        glibc = False
    if glibc and env.get(SWITCH) != "0":
        value = tunables(env.get("GLIBC_TUNABLES"))
        if value is not None:
            new["GLIBC_TUNABLES"] = value
    if env.get(MKL_SWITCH) != "0" and preloaded(env.get("LD_PRELOAD")) is None and is_amd():
        shim = mkl_shim()
        if shim is not None:
            new["LD_PRELOAD"] = preloads(env.get("LD_PRELOAD"), shim)
    return new


def tune_cli() -> None:
    """Run this process again with :func:`launch_environment`, where it is mwmr-torch's command
    line without it (no arguments; called by the package before anything else is imported)."""
    argv = list(getattr(sys, "orig_argv", ()))
    if is_cli(argv):
        run_again_tuned()
        start_worker_server(argv)


def command_args(argv: list[str]) -> list[str]:
    """The arguments of the command line that ``argv`` (``sys.orig_argv``) runs, after the
    ``mwmr-torch`` script or ``-m mwmr_torch.cli`` (empty where it is not the command line)."""
    return _cli_args(argv) or []


def wants_worker_server(args: list[str], env: dict[str, str], cores: int) -> bool:
    """Whether a command line with ``args`` starts the workers' server: a sweep or a bench on
    this machine's processes (not Ray's), not asking for help, with two workers or more
    (``MWMR_TORCH_WORKERS``, else ``cores``), the server not turned off.

    Args:
        args: the command's arguments (:func:`command_args`).
        env: the environment.
        cores: the cores this process may use.
    """
    if not args or args[0] not in POOLED or env.get(SERVER_SWITCH) == "0" or not sys.platform.startswith("linux"):
        return False
    if any(a in ("-h", "--help") for a in args[1:]):
        return False
    backend = [b for a, b in zip(args, args[1:]) if a == "--backend"] + \
        [a.partition("=")[2] for a in args if a.startswith("--backend=")]
    if backend and backend[-1] != "local":
        return False  # Ray's workers
    workers = env.get(WORKERS_ENV, "").strip()
    return (int(workers) if workers.isdigit() else cores) >= 2  # a bad value is the command's to report


def start_worker_server(argv: list[str]) -> bool:
    """Start multiprocessing's fork server, importing :data:`SERVED`, where
    :func:`wants_worker_server` says so; it ends with this process (stopped at exit, should it
    still be importing). Returns whether it started.

    Args:
        argv: the interpreter's command line (``sys.orig_argv``).
    """
    if not wants_worker_server(command_args(argv), dict(os.environ), usable_cores()):
        return False
    import atexit
    import multiprocessing
    import multiprocessing.forkserver as forkserver

    try:
        multiprocessing.set_forkserver_preload([SERVED])
        forkserver.ensure_running()
    except (OSError, ValueError, RuntimeError):
        return False  # the workers are spawned
    _SERVER[0] = True
    atexit.register(_stop_worker_server)
    return True


def _stop_worker_server() -> None:
    """At exit: stop the server (it would otherwise finish its imports before it saw this
    process gone) and reap it."""
    import multiprocessing.forkserver as forkserver
    import signal

    pid = getattr(forkserver._forkserver, "_forkserver_pid", None)
    if pid is None:
        return
    try:
        os.kill(pid, signal.SIGTERM)
        os.waitpid(pid, 0)
    except (OSError, ChildProcessError):
        pass


def worker_server() -> bool:
    """Whether this process started the workers' server (:func:`start_worker_server`): its
    sweep's and bench's workers are forked from it; no arguments."""
    return _SERVER[0]


def run_again_tuned() -> None:
    """Run this process's command line again with :func:`launch_environment` added (the same
    process id, arguments and environment otherwise), unless it has it already; a script calls
    it first thing (benchmarks/floor.py does, so that its loop steps as the command line's)."""
    argv = list(getattr(sys, "orig_argv", ()))
    if not sys.executable or not argv:
        return
    new = launch_environment(dict(os.environ))
    if not new:
        return
    try:
        sys.stdout.flush(), sys.stderr.flush()
        os.execve(sys.executable, [sys.executable, *argv[1:]], {**os.environ, **new})
    except OSError:
        pass  # the process goes on as it started


def setting() -> str | None:
    """The allocator setting this process started with (its ``GLIBC_TUNABLES``), for summaries."""
    return os.environ.get("GLIBC_TUNABLES")


def mkl_setting() -> str | None:
    """The MKL library this process was started with (its path in ``LD_PRELOAD``), for summaries."""
    return preloaded(os.environ.get("LD_PRELOAD"))

