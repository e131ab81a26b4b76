"""Command line.

    mwmr-torch train CONFIG.yaml [--set key.path=value ...] [--out DIR] [--no-progress]
    mwmr-torch train --resume RUN_DIR
    mwmr-torch report RUN_DIR
    mwmr-torch diagnose RUN_DIR [--window S]
    mwmr-torch evaluate RUN_DIR [--duration T] [--lqr]
    mwmr-torch iterate CONFIG.yaml [--set ...] [--iterations N] [--points K] [--out FILE]
    mwmr-torch table RUN_DIR...
    mwmr-torch sweep SWEEP.yaml [--out DIR] [--no-batch] [--backend local|ray] [--address ADDR] [--no-progress]
    mwmr-torch sweep --resume SWEEP_DIR [--backend local|ray] [--address ADDR] [--no-progress]
    mwmr-torch compare CONFIG.yaml [--set ...] [--out DIR] [--frozen RUN_DIR]
    mwmr-torch bench SUITE.yaml [--out DIR] [--backend local|ray] [--address ADDR] [--no-progress]
    mwmr-torch bench --resume BENCH_DIR [--backend local|ray] [--address ADDR] [--no-progress]
"""
from __future__ import annotations

import argparse
import json
import signal
import sys

from .core.config import ConfigError, load
from .core.errors import UsageError  # noqa: F401 - its home, re-exported


class _Parser(argparse.ArgumentParser):
    """argparse with errors as one line (no usage block), exit code 2."""

    def error(self, message):
        self.exit(2, f"mwmr-torch: error: {message} (see mwmr-torch --help)\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="mwmr-torch", description="Online actor–critic learning control runs.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    t = sub.add_parser("train", help="run one config and write a run folder")
    t.add_argument("config", nargs="?", help="YAML config file (see configs/)")
    t.add_argument("--resume", metavar="RUN_DIR", help="continue an interrupted run from its last checkpoint")
    t.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
                   help="override a config key (value parsed as YAML); repeatable")
    t.add_argument("--out", default="runs", help="parent folder of the new run folder (default: runs)")
    t.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    r = sub.add_parser("report", help="draw a run's figures into RUN_DIR/figures (and TensorBoard)")
    r.add_argument("run_dir", help="a run folder written by train")
    c = sub.add_parser("compare", help="the Fig. 7 comparison of controllers on one config")
    c.add_argument("config", help="YAML config (mecanum3 tracking)")
    c.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE")
    c.add_argument("--out", default="runs", help="parent folder of the new run folder (default: runs)")
    c.add_argument("--frozen", metavar="RUN_DIR", help="also run the learned policy with this run's final weights")
    sw = sub.add_parser("sweep", help="run a sweep file (grid/zip over config keys), batched where possible")
    sw.add_argument("sweep", nargs="?", help="sweep YAML file")
    sw.add_argument("--resume", metavar="SWEEP_DIR", help="finish an interrupted sweep in its folder")
    sw.add_argument("--out", default="runs", help="parent folder of the sweep folder (default: runs)")
    sw.add_argument("--no-batch", action="store_true", help="run every member on its own (for comparison)")
    sw.add_argument("--backend", choices=("local", "ray"), default="local",
                    help="where the jobs (one per batch) run: here, or on Ray (pip install 'mwmr-torch[ray]')")
    sw.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray instance)")
    sw.add_argument("--no-progress", action="store_true", help="hide the progress bar over members")
    be = sub.add_parser("bench", help="run a bench suite (problems × bases × seeds) and rank the bases")
    be.add_argument("suite", nargs="?", help="bench suite YAML file (e.g. configs/bench/bases.yaml)")
    be.add_argument("--resume", metavar="BENCH_DIR", help="finish an interrupted bench in its folder")
    be.add_argument("--out", default="runs", help="parent folder of the bench folder (default: runs)")
    be.add_argument("--backend", choices=("local", "ray"), default="local",
                    help="where the batches of cells run: here, or on Ray (pip install 'mwmr-torch[ray]')")
    be.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray instance)")
    be.add_argument("--no-progress", action="store_true", help="hide the progress bar over cells")
    tb = sub.add_parser("table", help="a markdown table of run folders' summaries")
    tb.add_argument("run_dirs", nargs="+", help="run folders (or folders holding run folders)")
    ev = sub.add_parser("evaluate", help="roll out a finished run's frozen actor (and the LQR) and score it by (14)")
    ev.add_argument("run_dir", help="a completed run folder")
    ev.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the run's duration)")
    ev.add_argument("--lqr", action="store_true", help="require the LQR comparison (Mecanum tracking runs)")
    ev.add_argument("--no-progress", action="store_true", help="hide the computed optimum's progress lines")
    ev.add_argument("--no-optimum", action="store_true", help="where no V* is known, do not compute the optimum "
                    "(minutes on long tracking runs; cached per problem once computed)")
    op = sub.add_parser("optimum", help="the optimal cost J*_T(x0) of a config's problem, by direct optimal control")
    op.add_argument("config", help="YAML config (its plant, task, cost and x0)")
    op.add_argument("--horizon", type=float, default=None, help="T in seconds (default: the config's duration)")
    op.add_argument("--dt", type=float, default=None, help="the fine grid's step (default: T/50, at most 0.2 s "
                    "and 0.5 / the linearization's fastest rate)")
    op.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE")
    op.add_argument("--json", action="store_true", help="end with the result as one JSON line")
    op.add_argument("--no-cache", action="store_true", help="compute again, and do not store the result")
    op.add_argument("--no-progress", action="store_true", help="hide the L-BFGS progress lines")
    it = sub.add_parser("iterate", help="offline policy iteration on the config's basis and sampler (what it can hold)")
    it.add_argument("config", help="YAML config with critic.extrapolation (its sampler draws the points)")
    it.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE")
    it.add_argument("--iterations", type=int, default=5, help="policy evaluations (default 5)")
    it.add_argument("--points", type=int, default=4000, help="sampled points per evaluation (default 4000)")
    it.add_argument("--out", default=None, metavar="FILE", help="also write the rows as JSON")
    d = sub.add_parser("diagnose", help="persistence of excitation per window and Theorem 1's gain conditions")
    d.add_argument("run_dir", help="a run folder written by train")
    d.add_argument("--window", type=float, default=10.0, help="window length in simulated seconds (default 10)")
    return p


#: exit code of a run stopped because its folder could not be written (sysexits' EX_IOERR)
EXIT_IO = 74


def _table(args) -> int:
    from .apps.report import table

    rows = table(args.run_dirs)
    keys = list(rows[0])
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for r in rows:
        print("| " + " | ".join(str(r[k]) for k in keys) + " |")
    return 0


def _diagnose(args) -> int:
    from .apps.report import diagnose

    out = diagnose(args.run_dir, args.window)
    th = out["theorem1"]
    if th is not None:
        verdict = "met" if th["satisfiable"] else (f"violated (α₂ ≥ {th['gamma0_max']:g} vs α₂,max = "
                                                   f"{th['alpha2_max']:.3g}: factor {th['violation_factor']:.3g})")
        print(f"Theorem 1 gain conditions: {verdict}")
    print(f"excitation: eigenvalues of ∫σ̄σ̄ᵀdt over {args.window:g}-s windows (N = {out['N']})")
    print(f"{'window (s)':>16} {'λ_min':>11} {'λ_max':>11} {'rank':>5}")
    for row in out["excitation"]:
        print(f"{row['start']:7.1f}–{row['end']:<7.1f} {row['lambda_min']:11.3e} {row['lambda_max']:11.3e} {row['rank']:5d}")
    return 0


def _iterate(args) -> int:
    from .apps.iterate import iterate, write

    if args.iterations < 1 or args.points < 1:
        print("mwmr-torch: error: --iterations and --points must be positive", file=sys.stderr)
        return 2
    cfg = load(args.config, args.overrides)
    if not cfg["critic"]["extrapolation"]["points"]:
        raise ConfigError("critic.extrapolation.points", "iterate draws its points from the extrapolation sampler: set it > 0")

    def show(row):
        res = "      —" if row["residual"] is None else f"{row['residual']:7.3f}"
        ratio = f"  ratio {row['ratio']:.4f}" if "ratio" in row else ""
        print(f"iteration {row['iteration']:2d}  residual {res}  cost {row['cost']:.6g}{ratio}  band {row['band']:.4g}"
              f"  ({row['status']})", flush=True)

    out = iterate(cfg, args.iterations, args.points, cfg["seed"], show)
    if "lqr" in out:
        print(f"     LQR: cost {out['lqr']['cost']:.6g}  band {out['lqr']['band']:.4g}")
    if args.out:
        write(out, args.out)
    return 0


def _evaluate(args) -> int:
    from .apps.evaluate import evaluate

    say = None if args.no_progress else (lambda line: print(line, file=sys.stderr, flush=True))
    out = evaluate(args.run_dir, args.duration, lqr=True if args.lqr else None, progress=say,
                   optimum=not args.no_optimum)
    band, peak, ise = (("band", "peak |τ|", "ise") if out.get("task") == "tracking"
                       else ("late max |x|", "peak |u|", "∫‖x‖²"))  # regulation: the state and its one input
    for who in ("learned", "lqr"):
        if who in out:
            r = out[who]
            print(f"{who:>8}: cost {r['cost']:.6g}  {band} {r['band']:.4g}  {ise} {r['ise']:.4g}  {peak} {r['peak_tau']:.4g}"
                  f"  ({r['status']}{': ' + r['reason'] if r.get('reason') else ''})")
    opt = out.get("optimal", {"source": None, "cost": float("nan")})
    if opt["source"] == "known":
        print(f" optimal: V*(x0) {opt['cost']:.6g}  ({opt['note']})")
        print(f"   ratio: {out['ratio']:.6f}  (learned cost / V*(x0), horizon {out['horizon']:g} s, "
              f"V*(x(T))/V*(x0) = {out['tail']:.2g})")
    elif opt["source"] == "computed":
        print(f" optimal: J*_T(x0) {opt['cost']:.6g}  (computed over T = {opt['horizon']:g} s; "
              f"{'converged' if opt['converged'] else 'NOT converged'}, grids agree to {opt['refinement']:.2g})")
        print(f"   ratio: {out['ratio']:.6f}  (learned cost / J*_T(x0))")
    if "lqr" in out:
        print(f"     LQR: ratio {out['lqr_ratio']:.4f}  (learned cost / LQR cost)"
              + (f"; LQR / optimum {out['lqr']['cost'] / opt['cost']:.4f}" if "optimal" in out else ""))
    print(f"{args.run_dir.rstrip('/')}/evaluation.json")
    return 0


def _optimum(args) -> int:
    import json

    from .apps.optimum import optimum

    say = None if args.no_progress else (lambda line: print(line, file=sys.stderr, flush=True))
    try:
        out = optimum(args.config, args.horizon, args.overrides, args.dt, not args.no_cache, say)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    where = "cached" if out["cached"] else f"{out['seconds']:.1f} s"
    print(f"J*_T(x0) = {out['cost']:.10g}  over T = {out['horizon']:g} s  (dt {out['dt']:.4g}, {where})")
    print(f"  grids agree to {out['refinement']:.2g}, RK4 error {out['integration']:.2g}, "
          f"{'converged' if out['converged'] else 'NOT converged: ' + out['note']}")
    print(f"  stabilizer: {out['stabilizer']}")
    if out["known"] is not None:
        print(f"  known V*(x0) = {out['known']:.10g}  (J*_T / V* = {out['cost'] / out['known']:.6f})")
    if args.json:
        print(json.dumps(out))
    return 0 if out["converged"] else 1


def _report(args) -> int:
    from .apps.report import report

    for p in report(args.run_dir):
        print(p)
    return 0


def _sweep(args) -> int:
    from .apps.sweep import resume, sweep

    if (args.sweep is None) == (args.resume is None):
        raise UsageError("give either SWEEP.yaml or --resume SWEEP_DIR")
    if args.resume and args.no_batch:
        raise UsageError("--no-batch cannot change a sweep being resumed")
    kw = dict(log=lambda s: print(s, file=sys.stderr), backend=args.backend, address=args.address,
              progress=False if args.no_progress else None)
    out = _long_work("sweep", "SWEEP_DIR", lambda: resume(args.resume, **kw) if args.resume else
                     sweep(args.sweep, args.out, batch=not args.no_batch, **kw))
    if isinstance(out, int):
        return out
    print((out / "sweep.md").read_text())
    print(out)
    return 0


def _bench(args) -> int:
    from .apps.bench import bench, resume

    if (args.suite is None) == (args.resume is None):
        raise UsageError("give either SUITE.yaml or --resume BENCH_DIR")
    kw = dict(log=lambda s: print(s, file=sys.stderr), backend=args.backend, address=args.address,
              progress=False if args.no_progress else None)
    out = _long_work("bench", "BENCH_DIR",
                     lambda: resume(args.resume, **kw) if args.resume else bench(args.suite, args.out, **kw))
    if isinstance(out, int):
        return out
    print((out / "bench.md").read_text())
    print(out)
    return 0


#: exit code of a sweep or bench whose Ray cluster went away (sysexits' EX_TEMPFAIL: resume it later)
EXIT_LOST = 75


def _long_work(command: str, folder: str, run):
    """A run, sweep or bench with SIGTERM and Ctrl-C stopping it cleanly (checkpointed; a
    sweep's or bench's finished members' tables written): the folder, or an exit code.

    Args:
        command: ``train``, ``sweep`` or ``bench`` (for the resume line).
        folder: what to name where an exception does not carry its ``folder``.
        run: the work, called with SIGTERM raising :class:`~mwmr_torch.core.errors.Interrupted`
            and SIGINT ``KeyboardInterrupt`` (:func:`~mwmr_torch.core.errors.stop_signal`: at
            once, or at the end of a sample's sinks).
    """
    from .core.errors import ClusterLost, Interrupted, WriteError, stop_signal

    # both raise at once, or at the end of a sample's sinks (core.errors.held_signals)
    previous = signal.signal(signal.SIGTERM, stop_signal), signal.signal(signal.SIGINT, stop_signal)
    try:
        return run()
    except (KeyboardInterrupt, Interrupted) as exc:
        print(f"mwmr-torch: interrupted; checkpoint written, resume with mwmr-torch {command} --resume "
              f"{getattr(exc, 'folder', folder)}", file=sys.stderr)
        return 128 + int(getattr(exc, "signum", signal.SIGINT))
    except ClusterLost as exc:
        print(f"mwmr-torch: error: {exc}; finish it later with mwmr-torch {command} --resume "
              f"{getattr(exc, 'folder', folder)}", file=sys.stderr)
        return EXIT_LOST
    except WriteError as exc:  # mid-run (a full disk): the last checkpoint on disk is resumable
        print(f"mwmr-torch: error: {exc}; the last checkpoint on disk is kept: free space, then "
              f"mwmr-torch {command} --resume {getattr(exc, 'folder', folder)}", file=sys.stderr)
        return EXIT_IO
    except OSError as exc:
        raise UsageError(f"cannot write the {command} folder: {exc}") from None
    finally:
        signal.signal(signal.SIGTERM, previous[0])
        signal.signal(signal.SIGINT, previous[1])


def _compare(args) -> int:
    from .apps.compare import compare

    run_dir = compare(load(args.config, args.overrides), args.out, args.frozen)
    print((run_dir / "comparison.md").read_text())
    print(run_dir)
    return 0


def _train(args) -> int:
    from .apps.train import resume, train

    if (args.config is None) == (args.resume is None):
        raise UsageError("give either CONFIG or --resume RUN_DIR")
    if args.resume and args.overrides:
        raise UsageError("--set cannot change a run being resumed")
    progress = False if args.no_progress else None
    run_dir = _long_work("train", "RUN_DIR", lambda: resume(args.resume, progress) if args.resume else
                         train(load(args.config, args.overrides), args.out, progress))
    if isinstance(run_dir, int):
        return run_dir
    summary = json.loads((run_dir / "summary.json").read_text())
    line = (f"{summary['status']}: {run_dir}  t={summary['t_final']:.6g}s  nfev={summary['nfev']}  "
            f"wall={summary['wall_seconds']:.1f}s")
    if summary.get("error_band"):
        line += f"  |e|max(last third)={summary['error_band']['abs_max']:.4g}"
    print(line)
    if summary["status"] != "completed":
        print(f"mwmr-torch: run {summary['status']}: {summary['reason']}", file=sys.stderr)
        return 1
    return 0


COMMANDS = {"train": _train, "report": _report, "diagnose": _diagnose, "table": _table, "sweep": _sweep,
            "compare": _compare, "evaluate": _evaluate, "bench": _bench,
            "iterate": _iterate, "optimum": _optimum}


def _one_line_messages(quiet: bool) -> None:
    """Warnings as one ``mwmr-torch: warning: …`` line each; the package's notices as
    ``mwmr-torch: …`` lines, those of a compile (a minute or more of no progress) even with
    ``--no-progress``, the others hidden by it."""
    import logging
    import warnings

    NOTICE = 25  # mwmr_torch.solvers.compiled.NOTICE, without importing torch for a bad command line

    warnings.formatwarning = lambda message, category, *a, **k: f"mwmr-torch: warning: {message}\n"
    log = logging.getLogger("mwmr_torch")
    handler = next((h for h in log.handlers if getattr(h, "mwmr_cli", False)), None)
    if handler is None:  # main() may run more than once in a process: one handler, today's stderr
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("mwmr-torch: %(message)s"))
        handler.mwmr_cli = True
        log.addHandler(handler)
    handler.setStream(sys.stderr)
    log.setLevel(NOTICE if quiet else logging.INFO)  # a compile's notice shows either way


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``mwmr-torch`` command.

    Args:
        argv: arguments (``sys.argv[1:]`` by default).

    Returns:
        Exit code: 0 completed, 1 diverged, 2 bad input, 74 the run folder could not be
        written mid-run (a full disk; resumable), 75 a sweep's or bench's Ray cluster went away
        (resumable), 130 interrupted (Ctrl-C), 143 stopped by SIGTERM.
    """
    from .apps.report import RunFolderError
    from .io.checkpoint import CheckpointError

    args = _parser().parse_args(argv)
    _one_line_messages(quiet=getattr(args, "no_progress", False))
    try:
        return COMMANDS[args.command](args)
    except (ConfigError, RunFolderError, CheckpointError, UsageError) as exc:
        print(f"mwmr-torch: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # a command without a checkpoint to point to (train's own is above)
        print(f"mwmr-torch: interrupted; {args.command} wrote nothing more", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
