"""The trainer's command-line commands (`overseer run`, `reproduce`, `blocker-study`), one module
each, their shared arguments made from the run settings (`arguments`); `app.cli` adds the web
app's commands to the same `overseer`. Nothing in the trainer imports this package."""

from __future__ import annotations

import argparse
import sys

from trainer.cli.blocker_study import add_blocker_study_parser
from trainer.cli.reproduce import add_reproduce_parser
from trainer.cli.run import add_run_parser
from trainer.errors import EXIT_USAGE, OverseerError


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Registers the trainer's commands on an `overseer` sub-parser set."""
    add_run_parser(sub)
    add_reproduce_parser(sub)
    add_blocker_study_parser(sub)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="overseer", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_commands(sub)
    return parser


def dispatch(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> int:
    """Parses and runs a command; misuse exits 2 with the accepted choices."""
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # as typed, for the records
    try:
        return int(args.handler(args) or 0)
    except OverseerError as exc:
        print(f"overseer: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


def main(argv: list[str] | None = None) -> int:
    return dispatch(build_parser(), argv)
