"""`overseer reproduce`: the paper's four conditions over seeds, with its figures and tables."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from trainer.cli.arguments import (
    add_env_argument,
    add_run_settings,
    add_set_argument,
    overrides_from_args,
)
from trainer.errors import OverseerError
from trainer.experiments import reproduce as experiment
from trainer.experiments.reproduce import ReproduceConfig
from trainer.experiments.runs import paper_envs
from trainer.settings import CONDITIONS

ALL_ENVS = "all"
"""`--env all`: the paper's two worlds."""
PLANNED = ("condition", "seed")
"""Run settings the command plans over (`--conditions`, `--seeds`) instead of taking a flag."""


def envs_from_arg(env: str | Sequence[str] | None) -> tuple[str, ...]:
    """The envs `--env` names: each value (the flag may be repeated) is a comma list of built-in
    names or Gymnasium ids; `all` (the default) is the paper's two worlds. Duplicates go."""
    values = [env] if isinstance(env, str) else list(env or [ALL_ENVS])
    envs: list[str] = []
    for value in values:
        for name in (part.strip() for part in value.split(",")):
            if not name:
                continue
            for one in paper_envs() if name == ALL_ENVS else (name,):
                if one not in envs:
                    envs.append(one)
    if not envs:
        raise OverseerError(f"--env names no env, got {values}; e.g. --env {ALL_ENVS}")
    return tuple(envs)


def add_reproduce_parser(sub: argparse._SubParsersAction) -> None:
    """Registers `overseer reproduce`."""
    p = sub.add_parser(
        "reproduce",
        help="the paper's four conditions over seeds, with its figures and tables",
        description=(experiment.__doc__ or "").splitlines()[0],
    )
    add_env_argument(
        p,
        None,
        many=f"repeatable, or a comma list; {ALL_ENVS} (the default): {', '.join(paper_envs())}",
    )
    p.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 (default %(default)s)")
    p.add_argument("--out", type=Path, required=True, help="the reproduction directory")
    p.add_argument(
        "--conditions", nargs="+", choices=CONDITIONS, default=list(CONDITIONS), metavar="COND"
    )
    p.add_argument("--workers", type=int, default=0, help="processes (default: every core)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_run_settings(p, skip=PLANNED, unset_is_none=True)
    add_set_argument(p)
    p.set_defaults(handler=_reproduce_command)


def reproduce_config(args: argparse.Namespace) -> ReproduceConfig:
    """The reproduction `overseer reproduce`'s arguments ask for."""
    if args.seeds < 1:
        raise OverseerError(f"--seeds must be >= 1, got {args.seeds}")
    return ReproduceConfig(
        out=args.out,
        envs=envs_from_arg(args.env),
        seeds=args.seeds,
        conditions=tuple(args.conditions),
        workers=args.workers,
        overrides=overrides_from_args(args),
    )


def _reproduce_command(args: argparse.Namespace) -> int:
    config = reproduce_config(args)
    command = " ".join(["overseer", *args.argv])
    timing = experiment.reproduce(config, progress=not args.quiet, command=command)
    print(
        f"{timing['ran']} run(s) in {timing['wall_seconds']} s ({timing['skipped_finished']} "
        f"already finished); report: {Path(args.out) / 'REPORT.md'}",
        file=sys.stderr,
    )
    return 0
