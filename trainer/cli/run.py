"""`overseer run`: one condition on one env, headless, with the oracle as the human."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from trainer.cli.arguments import add_env_argument, add_run_settings, config_from_args
from trainer.export import DECISIONS_FILE, DecisionLog, Hooks, TensorBoardHooks
from trainer.results import save_run
from trainer.schedule import RunHooks, run
from trainer.settings import RunConfig


def add_run_parser(sub: argparse._SubParsersAction) -> None:
    """Registers `overseer run`: a flag for every run setting the command line may set."""
    p = sub.add_parser(
        "run",
        help="train one condition on one env, headless, with the oracle as the human",
        description="Runs the paper's schedule once and writes summary.json and metrics.csv.",
    )
    add_env_argument(p, RunConfig().env)
    p.add_argument("--out", type=Path, required=True, help="directory for the run's outputs")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--decisions",
        action="store_true",
        help=f"also keep every decision in {DECISIONS_FILE} (what `overseer export` needs)",
    )
    add_run_settings(p)
    p.set_defaults(handler=_run_command)


def _run_command(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    hooks: list[RunHooks] = []
    if config.tensorboard:
        hooks.append(TensorBoardHooks(config.tensorboard, config))
    if args.decisions:
        hooks.append(DecisionLog(args.out))
    try:
        result = run(config, progress=not args.quiet, hooks=Hooks(*hooks))
    finally:
        for hook in hooks:
            hook.close()  # type: ignore[attr-defined]
    out = save_run(args.out, result)
    shown = {k: v for k, v in result.summary.items() if k != "config"}
    print(json.dumps(shown, indent=2))
    print(f"wrote {out / 'summary.json'} and {out / 'metrics.csv'}", file=sys.stderr)
    return 0
