"""`overseer blocker-study`: the paper's blocker table, how good a blocker N human labels make."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from trainer.cli.arguments import (
    add_env_argument,
    add_run_settings,
    add_set_argument,
    overrides_from_args,
)
from trainer.envs import paper_blocker_env
from trainer.errors import OverseerError
from trainer.experiments import blocker_study as experiment
from trainer.experiments.blocker_study import SIZES, TEST_SIZE, BlockerStudyConfig
from trainer.experiments.report import blocker_table_path

SET_BY_THE_STUDY = ("condition", "seed", "handover")
"""Run settings the study sets itself: its sources' conditions, `--seeds`, and a handover just
past the labels it collects (the blocker is fitted outside the runs)."""


def add_blocker_study_parser(sub: argparse._SubParsersAction) -> None:
    """Registers `overseer blocker-study`."""
    p = sub.add_parser(
        "blocker-study",
        help="the paper's blocker table: accuracy, precision, recall from N human labels",
        description=(experiment.__doc__ or "").splitlines()[0],
    )
    add_env_argument(p, paper_blocker_env())
    p.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 (default %(default)s)")
    p.add_argument("--out", type=Path, required=True, help="directory for results and the table")
    p.add_argument("--sizes", type=int, nargs="+", default=list(SIZES), help="training sizes")
    p.add_argument("--test-size", type=int, default=TEST_SIZE, help="held-out labels")
    p.add_argument("--workers", type=int, default=0, help="processes (default: every core)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_run_settings(p, skip=SET_BY_THE_STUDY, unset_is_none=True)
    add_set_argument(p)
    p.set_defaults(handler=_blocker_study_command)


def _blocker_study_command(args: argparse.Namespace) -> int:
    if args.seeds < 1 or min(args.sizes) < 1 or args.test_size < 1:
        raise OverseerError("--seeds, --sizes and --test-size must be >= 1")
    config = BlockerStudyConfig(
        out=args.out,
        env=args.env,
        seeds=args.seeds,
        sizes=tuple(sorted(args.sizes)),
        test_size=args.test_size,
        workers=args.workers,
        overrides=overrides_from_args(args),
    )
    timing = experiment.blocker_study(config, progress=not args.quiet)
    print(
        f"{timing['ran']} job(s) in {timing['wall_seconds']} s; table: "
        f"{blocker_table_path(args.out, args.env)}",
        file=sys.stderr,
    )
    return 0
