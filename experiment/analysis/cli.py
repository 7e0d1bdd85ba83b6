"""``python -m experiment analyse SESSIONS_DIR --out REPORT_DIR [--run RUN_DIR]``."""

from __future__ import annotations

import argparse
import os
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sessions_dir", metavar="SESSIONS_DIR",
                        help="folder with one sub-folder per session (or one session folder)")
    parser.add_argument("--out", required=True, metavar="REPORT_DIR",
                        help="where report.html, report.md, figures/ and tables/ go")
    parser.add_argument("--run", metavar="RUN_DIR", default=None,
                        help="a trainer run folder (metrics.jsonl, manifest.json): adds the "
                             "training section")
    parser.add_argument("--exclude-partial", action="store_true",
                        help="leave unfinished sessions out of every analysis (they are still "
                             "named in the report)")


def main(args: argparse.Namespace) -> int:
    # Our own process: draw headless (the figures never need a GUI backend, and matplotlib
    # would otherwise probe for one the first time its settings are read).
    os.environ.setdefault("MPLBACKEND", "Agg")
    from experiment.analysis.load import AnalysisError
    from experiment.analysis.report import analyse

    try:
        report = analyse(args.sessions_dir, args.out, run_dir=args.run,
                         include_partial=not args.exclude_partial)
    except AnalysisError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    skipped = f", skipped {len(report.bad)} bad" if report.bad else ""
    print(f"analysed {report.n_sessions} sessions ({report.n_partial} partial{skipped}), "
          f"{report.n_trials} trials in {report.timings['total_s']:.1f} s → {report.html}")
    return 0
