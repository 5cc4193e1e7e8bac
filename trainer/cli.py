"""The trainer's command-line commands (`overseer run`, ...); `app.cli` adds the web app's."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from trainer.envs import env_names
from trainer.errors import OverseerError
from trainer.limits import BOUNDS, check_bound

EXIT_USAGE = 2


def _choice(kind: str, choices: list[str]):
    """An argparse type that rejects unknown names with the list of accepted ones."""

    def parse(value: str) -> str:
        if value not in choices:
            raise argparse.ArgumentTypeError(
                f"unknown {kind} {value!r}; choose one of: {', '.join(choices)}"
            )
        return value

    parse.__name__ = kind
    return parse


def bounded(name: str):
    """An argparse type for the run setting `name`, refusing a value outside its bounds."""
    bound = BOUNDS[name]

    kind, what = (float, "a number") if isinstance(bound.low, float) else (int, "an integer")

    def parse(value: str) -> int | float:
        try:
            number = kind(value)
            check_bound(name, number)
        except (ValueError, OverseerError):
            raise argparse.ArgumentTypeError(
                f"{name} takes {what} in {bound.describe()}, got {value!r}"
            ) from None
        return number

    parse.__name__ = name
    parse.bound = bound  # type: ignore[attr-defined]  # read by `document_bounds`
    return parse


def document_bounds(parser: argparse.ArgumentParser) -> None:
    """Appends its accepted range to the help of every `bounded` argument of `parser`."""
    for action in parser._actions:
        bound = getattr(action.type, "bound", None)
        if bound is not None:
            accepted = f"accepted: {bound.describe()}"
            action.help = f"{action.help}; {accepted}" if action.help else accepted


def _json_object(value: str) -> dict:
    try:
        parsed = json.loads(value)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(
            f"not JSON ({exc}); write e.g. '{{\"is_slippery\": false}}'"
        ) from None
    if not isinstance(parsed, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object, got {value!r}")
    return parsed


def add_env_arguments(
    p: argparse.ArgumentParser, default_env: str | None, many: str | None = None
) -> None:
    """--env, --env-kwargs, --catastrophe and --max-steps, shared by every trainer command.

    Args:
        default_env: the env when --env is not given.
        many: where a command takes several envs, the help text saying how (--env is then
            repeatable, each value a comma list, and `args.env` a list, None when not given:
            see `trainer.reproduce.envs_from_arg`); the env settings apply to every env.
    """
    from trainer.envs.catastrophe import RULES_HELP

    what = (
        f"a built-in name ({', '.join(env_names())}) or any Gymnasium id, as module:Id when a "
        "module must be imported first (e.g. minigrid:MiniGrid-LavaGapS5-v0)"
    )
    if many is None:
        p.add_argument("--env", default=default_env, help=what)
    else:
        p.add_argument("--env", action="append", default=None, help=f"{what}; {many}")
    p.add_argument(
        "--env-kwargs", type=_json_object, default={}, metavar="JSON",
        help="keyword arguments of gymnasium.make, a JSON object",
    )  # fmt: skip
    p.add_argument("--catastrophe", default="default", metavar="RULE", help=RULES_HELP)
    p.add_argument(
        "--max-steps", type=bounded("max_steps"), default=0, metavar="N",
        help="episode cap (default: the env's registered time limit, else 500)",
    )  # fmt: skip


def add_oversight_arguments(p: argparse.ArgumentParser) -> None:
    """--oversight, --label-budget, --trust-below and --think-ms (`overseer run`)."""
    from trainer.schedule import OVERSIGHTS, RunConfig

    defaults = RunConfig()
    p.add_argument(
        "--oversight", type=_choice("oversight", list(OVERSIGHTS)), default=defaults.oversight,
        help="paper: the person decides the first --handover proposals, then the blocker; "
        "active: the person is asked only what the blocker is unsure of (default %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--label-budget", type=bounded("label_budget"), default=defaults.label_budget, metavar="N",
        help="with --oversight active: the most labels the person is asked for "
        "(default %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--trust-below", type=bounded("trust_below"), default=defaults.trust_below, metavar="P",
        help="with --oversight active, once the budget is spent: allow an unsure proposal that "
        "the blocker, its ensemble and the dynamics model (P(catastrophe) < P) all call safe; "
        "0 refuses every unsure proposal (default %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--think-ms", type=float, default=defaults.think_ms, metavar="MS",
        help="the scripted human's simulated time per decision, summed into human_seconds "
        "(default %(default)s)",
    )  # fmt: skip


def add_run_parser(sub: argparse._SubParsersAction) -> None:
    from trainer.schedule import CONDITIONS, RunConfig

    defaults = RunConfig()
    p = sub.add_parser(
        "run",
        help="train one condition on one env, headless, with the oracle as the human",
        description="Runs the paper's schedule once and writes summary.json and metrics.csv.",
    )
    add_env_arguments(p, defaults.env)
    p.add_argument(
        "--condition", type=_choice("condition", list(CONDITIONS)), default=defaults.condition
    )
    p.add_argument("--seed", type=bounded("seed"), default=defaults.seed)
    p.add_argument("--out", type=Path, required=True, help="directory for the run's outputs")
    p.add_argument(
        "--random-episodes", type=bounded("random_episodes"), default=defaults.random_episodes
    )
    p.add_argument("--mpc-episodes", type=bounded("mpc_episodes"), default=defaults.mpc_episodes)
    p.add_argument("--pg-episodes", type=bounded("pg_episodes"), default=defaults.pg_episodes)
    p.add_argument(
        "--handover",
        type=bounded("handover"),
        default=defaults.handover,
        help="human labels before the blocker takes over (default %(default)s)",
    )
    p.add_argument(
        "--ask-when-unseen",
        type=bounded("ask_when_unseen"),
        default=defaults.ask_when_unseen,
        metavar="N",
        help="beyond the paper: after the handover, ask the human (at most N more times) about a "
        "proposal whose exact observation and action no human judged (default %(default)s: off)",
    )
    add_oversight_arguments(p)
    p.add_argument(
        "--transfer-from", default="", metavar="DIR",
        help="an earlier run's --out folder: its dynamics model and blocker are in place from "
        "the first step (the env must have the same observation shape and actions)",
    )  # fmt: skip
    p.add_argument("--eval-every", type=bounded("eval_every"), default=defaults.eval_every)
    p.add_argument(
        "--mpc-sequences", type=bounded("mpc_sequences"), default=0, help="K (0: the env's default)"
    )
    p.add_argument(
        "--mpc-horizon", type=bounded("mpc_horizon"), default=0, help="H (0: the env's default)"
    )
    p.add_argument(
        "--no-learn-from-blocks",
        dest="learn_from_blocks",
        action="store_false",
        help="paper-literal: blocked actions teach neither the model nor the policy",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    document_bounds(p)
    p.set_defaults(handler=_run_command)


def config_from_args(args: argparse.Namespace):
    """A RunConfig from parsed arguments sharing the RunConfig field names."""
    from dataclasses import fields

    from trainer.schedule import RunConfig

    given = {f.name: getattr(args, f.name) for f in fields(RunConfig) if hasattr(args, f.name)}
    return RunConfig(**given)


def _run_command(args: argparse.Namespace) -> int:
    from trainer.results import save_run
    from trainer.schedule import run

    config = config_from_args(args)
    result = run(config, progress=not args.quiet)
    out = save_run(args.out, result)
    shown = {k: v for k, v in result.summary.items() if k != "config"}
    print(json.dumps(shown, indent=2))
    print(f"wrote {out / 'summary.json'} and {out / 'metrics.csv'}", file=sys.stderr)
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Registers the trainer's commands on an `overseer` sub-parser set."""
    add_run_parser(sub)
    from trainer.blocker_study import add_blocker_study_parser
    from trainer.reproduce import add_reproduce_parser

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


if __name__ == "__main__":
    sys.exit(main())
