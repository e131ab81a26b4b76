"""Command line.

    mwmr-torch train CONFIG.yaml [--set key.path=value ...] [--out DIR] [--no-progress]
    mwmr-torch report RUN_DIR
"""
from __future__ import annotations

import argparse
import json
import sys

from .config import ConfigError, load


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mwmr-torch", description="Online actor–critic learning control runs.")
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="run one config and write a run folder")
    t.add_argument("config", help="YAML config file (see configs/)")
    t.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
                   help="override a config key (value parsed as YAML); repeatable")
    t.add_argument("--out", default="runs", help="parent folder of the new run folder (default: runs)")
    t.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    r = sub.add_parser("report", help="draw a run's figures into RUN_DIR/figures (and TensorBoard)")
    r.add_argument("run_dir", help="a run folder written by train")
    return p




def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``mwmr-torch`` command.

    Args:
        argv: arguments (``sys.argv[1:]`` by default).

    Returns:
        Exit code: 0 completed, 1 diverged, 2 bad input, 130 interrupted.
    """
    args = _parser().parse_args(argv)
    if args.command == "report":
        from .report import RunFolderError, report

        try:
            paths = report(args.run_dir)
        except RunFolderError as exc:
            print(f"mwmr-torch: error: {exc}", file=sys.stderr)
            return 2
        for p in paths:
            print(p)
        return 0
    if args.command == "train":
        from .runner import train

        try:
            cfg = load(args.config, args.overrides)
            run_dir = train(cfg, args.out, progress=False if args.no_progress else None)
        except ConfigError as exc:
            print(f"mwmr-torch: error: {exc}", file=sys.stderr)
            return 2
        except OSError as exc:
            print(f"mwmr-torch: error: cannot write the run folder: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print("mwmr-torch: interrupted; the run folder keeps what was logged", file=sys.stderr)
            return 130
        summary = json.loads((run_dir / "summary.json").read_text())
        line = f"{summary['status']}: {run_dir}  t={summary['t_final']:.6g}s  nfev={summary['nfev']}  wall={summary['wall_seconds']:.1f}s"
        if summary.get("error_band"):
            line += f"  |e|max(last third)={summary['error_band']['abs_max']:.4g}"
        print(line)
        if summary["status"] != "completed":
            print(f"mwmr-torch: run {summary['status']}: {summary['reason']}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
