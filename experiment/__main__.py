"""``python -m experiment SUBCOMMAND``: one entry point for every front-end job.

Each subcommand lives in its own module exposing ``configure(parser)`` and ``main(args) -> int``;
modules are imported only when their subcommand runs, so ``--help`` stays fast and a broken
optional module cannot take the others down.
"""

from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMANDS = {
    "replay": ("experiment.replay", "play a model live, or save an animation"),
    "record-drive": ("experiment.record_drive", "drive the car by keyboard and save the drive"),
    "run": ("experiment.app", "run a behavioural session with a participant"),
    "simulate": ("experiment.simulate", "run sessions headless with simulated participants"),
    "analyse": ("experiment.analysis.cli", "turn session folders into a report"),
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="python -m experiment",
                                     description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", metavar="SUBCOMMAND")
    for name, (_, help_text) in SUBCOMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    if not argv or argv[0] in {"-h", "--help"} or argv[0] not in SUBCOMMANDS:
        parser.print_help()
        return 0 if not argv or argv[0] in {"-h", "--help"} else 2
    module = importlib.import_module(SUBCOMMANDS[argv[0]][0])
    sub_parser = argparse.ArgumentParser(prog=f"python -m experiment {argv[0]}",
                                         description=SUBCOMMANDS[argv[0]][1])
    module.configure(sub_parser)
    args = sub_parser.parse_args(argv[1:])
    return int(module.main(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
