"""The folder of a sweep or a bench and the jobs that fill it: the plan written before any job
runs, the member folders made up front, the backends that run the jobs (here, in a spawned
process with a wall-clock budget — :mod:`.budgeted` —, on Ray) and ``--resume``.

A sweep (or bench) folder holds::

    plan.json                what runs: the command, its source file, the members' folders and swept
                             values, the batches (groups of members); ``complete`` once all ran
    000-<label>-<time>/      one run folder per member: config.yaml from the start, TensorBoard events
                             as the batch runs, trajectory.npz and summary.json when it ends
    .batches/<g>/            a running batch's checkpoint.pt and samples.bin, then its rows.json
                             (removed when the whole folder is finished)
    sweep.csv, sweep.md, …   the tables (the members finished so far, after an interruption)

A job is :func:`~mwmr_torch.apps.batch.run_group` on one batch; a job run again on the same
``.batches/<g>`` continues from its checkpoint, and a finished one returns its rows without
running, so that ``--resume`` runs exactly what is unfinished.
"""
from __future__ import annotations

import json
import multiprocessing
import multiprocessing.pool
import shutil
import tempfile
from pathlib import Path

from ..core.config import ConfigError, load, parse_yaml
from ..core.errors import ClusterLost, ResumeError  # noqa: F401 - its home, re-exported
from ..core.registry import one_line
from ..core.threads import job_threads, local_workers
from ..io.rundir import new_run_dir, write_config, write_json
from .batch import ROWS, run_group

BACKENDS = ("local", "ray")
PLAN = "plan.json"
WORK = ".batches"
FORMAT = 1


def make_folder(out_dir, name: str, command: str, source, members: list[dict], groups: list[list[int]],
                spec: dict) -> tuple[Path, dict]:
    """Create the folder, every member's run folder with its config.yaml, and ``plan.json``.

    Args:
        out_dir: parent folder.
        name: the sweep's or bench's name.
        command: ``sweep`` or ``bench``.
        source: the sweep file or suite it was read from.
        members: ``[{"label", "cfg", "swept", ...}]``; keys other than ``cfg`` go into the plan.
        groups: the batches, as lists of member indices.
        spec: the sweep file's or suite's contents (kept in the plan).

    Returns:
        (the folder, the plan).
    """
    folder = new_run_dir(out_dir, name)
    planned = []
    for i, m in enumerate(members):
        label = m["label"]
        run_dir = new_run_dir(folder, f"{i:03d}-{label}" if label else f"{i:03d}")
        write_config(run_dir, m["cfg"])
        planned.append({k: v for k, v in m.items() if k != "cfg"} | {"dir": run_dir.name})
    plan = {"format": FORMAT, "command": command, "source": str(Path(source).resolve()), "spec": spec,
            "members": planned, "groups": groups}
    write_json(folder / PLAN, plan)
    return folder, plan


def read_plan(folder, command: str) -> dict:
    """The plan of a folder to resume, each refusal one line: not such a folder, another
    command's, damaged (a member's folder or config missing), or already complete.

    Args:
        folder: the sweep or bench folder.
        command: ``sweep`` or ``bench``.

    Raises:
        ResumeError: the folder cannot be resumed (nothing in it is changed).
    """
    folder = Path(folder)
    path = folder / PLAN
    if not folder.is_dir():
        raise ResumeError(f"not a {command} folder: {folder}")
    if not path.is_file():
        raise ResumeError(f"{folder} has no {PLAN}: it is not a {command} folder written by this version")
    try:
        plan = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        raise ResumeError(f"{path} is damaged (not valid JSON)") from None
    if not isinstance(plan, dict) or plan.get("format") != FORMAT or not isinstance(plan.get("members"), list):
        fmt = plan.get("format") if isinstance(plan, dict) else None
        raise ResumeError(f"{path} is damaged or from another version (format {fmt!r})")
    if plan.get("command") != command:
        raise ResumeError(f"{folder} is a {plan.get('command')} folder: resume it with mwmr-torch {plan.get('command')} --resume")
    for m in plan["members"]:
        if not (folder / str(m.get("dir")) / "config.yaml").is_file():
            raise ResumeError(f"{folder} is damaged: member folder {m.get('dir')} or its config.yaml is missing")
    if plan.get("complete"):
        raise ResumeError(f"{folder} is complete: nothing to resume")
    return plan


def check_backend(backend: str) -> None:
    """``local`` or ``ray``, else one line naming the choices.

    Args:
        backend: the backend asked for.
    """
    if backend not in BACKENDS:
        raise ConfigError("", f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")


class Backend:
    """The jobs' runner of a backend, as a context: ``with Backend("ray", address) as run:``
    gives ``run(jobs, log)`` (Ray is reached on entry, before any folder is made, and shut
    down on exit).

    Args:
        backend: ``local`` or ``ray``.
        address: the Ray cluster's address (None: a local instance).
    """

    def __init__(self, backend: str, address: str | None = None):
        check_backend(backend)
        self.ray = RayJobs(address) if backend == "ray" else None

    def __enter__(self):
        if self.ray is None:
            return local_jobs
        self.ray.__enter__()
        return self.ray.run

    def __exit__(self, *exc):
        if self.ray is not None:
            self.ray.__exit__(*exc)


def reopen(folder, command: str) -> tuple[Path, dict, list[dict]]:
    """A folder to resume: the folder, its plan and its members' configs.

    Args:
        folder: the sweep or bench folder.
        command: ``sweep`` or ``bench``.

    Raises:
        ResumeError: see :func:`read_plan` and :func:`member_configs`.
    """
    folder = Path(folder)
    plan = read_plan(folder, command)
    return folder, plan, member_configs(folder, plan)


def member_configs(folder: Path, plan: dict) -> list[dict]:
    """Each member's config, read back from its config.yaml.

    Args:
        folder: the folder.
        plan: its plan.

    Raises:
        ResumeError: a config that no longer loads (the message names it).
    """
    out = []
    for m in plan["members"]:
        path = folder / m["dir"] / "config.yaml"
        try:
            cfg = load(path)
            # as written: load() would add the member's own folder, which differs between members of a batch
            cfg["plugin_path"] = list((parse_yaml(path.read_text()) or {}).get("plugin_path") or [])
        except (ConfigError, OSError) as exc:
            raise ResumeError(f"{path} no longer loads: {exc}") from None
        out.append(cfg)
    return out


def jobs_of(folder: Path, plan: dict, cfgs: list, score=None) -> list[dict]:
    """One job per batch: its configs, member folders, swept values and work folder.

    Args:
        folder: the folder.
        plan: its plan.
        cfgs: every member's config.
        score: ``score(g)`` → the batch's picklable scorer (see :func:`~mwmr_torch.apps.batch.run_group`), or None.
    """
    return [{"cfgs": [cfgs[i] for i in idx], "dirs": [str(folder / plan["members"][i]["dir"]) for i in idx],
             "swept": [plan["members"][i].get("swept") or {} for i in idx], "work": str(folder / WORK / f"{g:03d}"),
             "score": score(g) if score is not None else None} for g, idx in enumerate(plan["groups"])]


def finished(job: dict) -> bool:
    """Whether a batch finished before (its work folder holds its rows).

    Args:
        job: the job.
    """
    return (Path(job["work"]) / ROWS).exists()


def record(job: dict, rows: list[dict]) -> None:
    """Record a batch's rows as final without running it (a bench batch past its budget).

    Args:
        job: the job.
        rows: its members' rows.
    """
    Path(job["work"]).mkdir(parents=True, exist_ok=True)
    write_json(Path(job["work"]) / ROWS, rows)


def done(folder: Path, plan: dict) -> None:
    """The whole folder is finished: mark its plan complete, remove the batches' work folders.

    Args:
        folder: the folder.
        plan: its plan.
    """
    plan["complete"] = True
    write_json(Path(folder) / PLAN, plan)
    shutil.rmtree(Path(folder) / WORK, ignore_errors=True)


def run_job(job: dict, threads: int | None = None) -> tuple:
    """Run one job (in this process, a spawned one or a Ray worker).

    Args:
        job: the job (see :func:`jobs_of`).
        threads: intra-op threads to use (None: leave torch's setting).
    """
    if threads is not None:
        import torch

        torch.set_num_threads(threads)
    return run_group(job["cfgs"], job["dirs"], job["swept"], job["work"], job["score"])


def local_jobs(jobs: list[dict], log):
    """Run the jobs on this machine; yields ``(g, (rows, reran))`` as they end. With one
    unfinished job, or one worker (:func:`~mwmr_torch.core.threads.local_workers`:
    ``MWMR_TORCH_WORKERS``, else the machine's cores), here, one after another; else in a pool
    of that many worker processes, one intra-op thread each (:func:`pooled_jobs`), whose
    batches end in any order. A job's exception ends the run, as here.

    Args:
        jobs: the jobs.
        log: where progress lines go.
    """
    todo = {g for g, job in enumerate(jobs) if not finished(job)}
    workers = min(local_workers(), len(todo))
    if workers > 1:
        yield from pooled_jobs(jobs, log, workers)
        return
    for g, job in enumerate(jobs):
        if g in todo:
            log(f"group {g + 1}/{len(jobs)}: {len(job['cfgs'])} member(s)")
        yield g, run_job(job)


def pooled_jobs(jobs: list[dict], log, workers: int):
    """The jobs in a pool of ``workers`` processes (:func:`worker_context`; each takes job after
    job: no start-up per job), yielding ``(g, (rows, reran))`` as each ends; finished jobs' rows
    come first, read here. The workers ignore SIGINT: an interrupt is this process's, which
    stops them (their batches resume from their last checkpoints). A job's exception is raised
    here (its own class where it pickles).

    Args:
        jobs: the jobs.
        log: where progress lines go.
        workers: the processes.
    """
    todo = yield from _finished_first(jobs)
    if not todo:
        return
    context = worker_context()
    log(f"{len(todo)} group(s) on {workers} worker processes"
        + (" (forked from the command's server)" if context.get_start_method() == "forkserver" else ""))
    pool = multiprocessing.pool.Pool(workers, initializer=_worker, initargs=(job_threads(),), context=context)
    try:
        for g, (kind, value) in pool.imap_unordered(_pooled, [(g, jobs[g]) for g in todo]):
            if kind != "ok":
                raise value if isinstance(value, BaseException) else RuntimeError(value)
            log(f"group {g + 1}/{len(jobs)} done: {len(jobs[g]['cfgs'])} member(s)")
            yield g, value
        pool.close()
    finally:
        pool.terminate()
        pool.join()


class _Parent(multiprocessing.get_context("spawn").Process):
    """A spawned worker that may have children of its own: a pool's are daemonic, and a
    daemonic process may not start one (a batch's loop compiles in a child process within its
    budget, and beside a run). It still ends with this process: the pool terminates its
    workers, and each asks for a SIGTERM when its parent dies (:func:`_child_of_this_run`)."""

    @property
    def daemon(self):
        return False

    @daemon.setter
    def daemon(self, value):
        pass


class _Parents(type(multiprocessing.get_context("spawn"))):
    """The spawn context of :class:`_Parent` workers."""

    Process = _Parent


class _ForkedParent(multiprocessing.get_context("forkserver").Process):
    """:class:`_Parent`, forked from the command's server (:func:`worker_context`)."""

    daemon = _Parent.daemon


class _ForkedParents(type(multiprocessing.get_context("forkserver"))):
    """The fork-server context of :class:`_ForkedParent` workers."""

    Process = _ForkedParent


def worker_context(parents: bool = True):
    """The start method of a sweep's or bench's worker processes: forked from the server the
    command line started as it began (``mwmr_torch._launch.worker_server``: torch imported there
    already, so a worker is ready at once, not after its own ~2 s import), else spawned.

    Args:
        parents: workers that may start processes of their own (:class:`_Parent`); False: the
            plain context.
    """
    from .._launch import worker_server

    method = "forkserver" if worker_server() else "spawn"
    if not parents:
        return multiprocessing.get_context(method)
    return _ForkedParents() if method == "forkserver" else _Parents()


def _finished_first(jobs: list[dict]):
    """Yield ``(g, (rows, reran))`` of the jobs that finished before (read here, in order) and
    return the indices of the others, in :func:`run_order`."""
    waiting = []
    for g, job in enumerate(jobs):
        if finished(job):
            yield g, run_job(job)
        else:
            waiting.append(g)
    return run_order(jobs, waiting)


def run_order(jobs: list[dict], todo: list[int]) -> list[int]:
    """The order in which workers take the jobs ``todo``: those without ``expected_seconds`` (what
    an earlier run of the job took: a bench's cells) in their order, then the others longest
    first — on several workers one long job taken last keeps one busy after the rest ran dry.

    Args:
        jobs: the jobs.
        todo: the indices of those to run.
    """
    return sorted(todo, key=lambda g: (jobs[g].get("expected_seconds") is not None, -(jobs[g].get("expected_seconds") or 0.0)))


def _worker(threads: int) -> None:
    import torch

    _child_of_this_run()
    torch.set_num_threads(threads)


def _child_of_this_run() -> None:
    """In a job's process: SIGINT ignored (the parent decides, and stops its workers), and on
    Linux a SIGTERM when the parent dies (a ``kill -9``'d sweep leaves no worker writing into
    its folder, where a ``--resume`` would meet it)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the parent's own stop is all there is
        pass


def _pooled(item):
    import pickle

    g, job = item
    try:
        return g, ("ok", run_job(job))
    except Exception as exc:  # noqa: BLE001 - raised again in the parent
        try:
            pickle.dumps(exc)
            return g, ("error", exc)
        except Exception:  # noqa: BLE001 - an exception that does not pickle: its text
            return g, ("error", one_line(exc))


def _shipped(job: dict, threads: int) -> tuple:
    """A job on a machine that does not share our disk: run into a temporary folder, return
    the members' files as bytes (no checkpoints survive the worker)."""
    with tempfile.TemporaryDirectory() as tmp:
        dirs = []
        for d, cfg in zip(job["dirs"], job["cfgs"]):
            local = Path(tmp) / Path(d).name
            local.mkdir()
            write_config(local, cfg)
            dirs.append(str(local))
        rows, reran = run_job(dict(job, dirs=dirs, work=None), threads)
        files = [{p.name: p.read_bytes() for p in Path(d).iterdir() if p.is_file()} for d in dirs]
    return rows, reran, files


class RayJobs:
    """Jobs on a Ray cluster: a local instance (``address`` None; the workers share this disk,
    so batches checkpoint and log live into the folder) or the cluster at ``address`` (each
    job's members' files come back when it ends). A worker that dies mid-job is retried
    (from the batch's checkpoint, where the disk is shared); a cluster that goes away raises
    :class:`ClusterLost`.

    Args:
        address: the cluster's address, or None.
        retries: how often a job whose worker died is run again.
        poll: seconds between looks at the cluster while no job ends.
    """

    def __init__(self, address: str | None = None, retries: int = 3, poll: float = 5.0):
        self.address, self.retries, self.poll = address, retries, poll

    def __enter__(self):
        try:
            import ray
        except ImportError:
            raise ConfigError("", "--backend ray needs Ray: pip install 'mwmr-torch[ray]'") from None
        self.ray = ray
        _check_reachable(self.address)
        self.started = not ray.is_initialized()
        if self.started:
            try:
                # "local": a fresh instance of our own, never a cluster `ray start` left on this machine
                ray.init(address=self.address or "local", include_dashboard=False, log_to_driver=False)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise ConfigError("", f"cannot reach the Ray cluster at {self.address!r}: {exc}") from None
        return self

    def __exit__(self, *exc):
        if self.started:
            self.ray.shutdown()

    def _alive(self) -> bool:
        """Whether the cluster's head still answers (its GCS port; a local instance always does)."""
        if self.address is None or self.address == "auto" or "://" in self.address:
            return True
        try:
            _check_reachable(self.address, timeout=self.poll)
        except ConfigError:
            return False
        return True

    def run(self, jobs: list[dict], log):
        """Send the unfinished jobs; yields ``(g, (rows, reran))`` as they end.

        Args:
            jobs: the jobs.
            log: where progress lines go.
        """
        ray = self.ray
        for g, job in enumerate(jobs):
            if finished(job):
                yield g, run_job(job)
        todo = [g for g, job in enumerate(jobs) if not finished(job)]
        if not todo:
            return
        threads = job_threads()
        remote = ray.remote(max_retries=self.retries, retry_exceptions=False)(run_job if self.address is None else _shipped)
        pending = {remote.remote(jobs[g], threads): g for g in todo}
        log(f"{len(pending)} job(s) sent to Ray ({ray.cluster_resources().get('CPU', 0):g} CPUs)")
        where = self.address or "the local Ray instance"
        while pending:
            try:
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=self.poll)
                if not ready:  # Ray waits forever on a cluster that went away: look for it ourselves
                    if not self._alive():
                        raise ClusterLost(f"lost the Ray cluster at {where} (its head no longer answers)")
                    continue
                g = pending.pop(ready[0])
                result = ray.get(ready[0])
            except ray.exceptions.RayTaskError as exc:  # report the job's own error, not Ray's wrapper
                cause = getattr(exc, "cause", None)
                raise (cause if isinstance(cause, Exception) else exc) from None
            except (ray.exceptions.RaySystemError, ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
                    ray.exceptions.ObjectLostError, ConnectionError) as exc:
                raise ClusterLost(f"lost the Ray cluster at {where} ({type(exc).__name__})") from None
            if self.address is not None:  # the members' files, written here
                rows, reran, files = result
                for d, contents in zip(jobs[g]["dirs"], files):
                    for name, data in contents.items():
                        (Path(d) / name).write_bytes(data)
                result = (rows, reran)
            log(f"group {g + 1}/{len(jobs)} done: {len(jobs[g]['cfgs'])} member(s)")
            yield g, result


def _check_reachable(address: str | None, timeout: float = 5.0) -> None:
    """Fail fast on a ``host:port`` nobody listens on (Ray itself retries for minutes)."""
    if not address or address == "auto" or "://" in address:
        return
    import socket

    host, _, port = address.rpartition(":")
    try:
        with socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout):
            pass
    except (OSError, ValueError) as exc:
        raise ConfigError("", f"cannot reach the Ray cluster at {address!r}: {exc}") from None


__all__ = ["Backend", "ClusterLost", "RayJobs", "ResumeError", "check_backend", "reopen", "done", "finished",
           "jobs_of", "local_jobs", "pooled_jobs", "worker_context",
           "make_folder", "member_configs", "read_plan", "record", "run_job"]
