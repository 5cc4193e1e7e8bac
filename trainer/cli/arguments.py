"""Command-line arguments made from the run settings (`trainer.settings`), shared by every
trainer command: each setting's flag, type, range and help come from its one declaration."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from typing import Any

from trainer.envs import env_names
from trainer.errors import OverseerError
from trainer.settings import RunConfig, Setting, exposed, run_setting, run_settings

ENV_SETTINGS = ("env_kwargs", "catastrophe", "max_steps")
"""The env's settings beside `--env`; in the experiment commands only values other than the
defaults become overrides, so results stored before these flags existed still match."""


def choice(kind: str, choices: Sequence[str]):  # noqa: ANN201 - an argparse type
    """An argparse type that rejects unknown names with the list of accepted ones."""

    def parse(value: str) -> str:
        if value not in choices:
            raise argparse.ArgumentTypeError(
                f"unknown {kind} {value!r}; choose one of: {', '.join(choices)}"
            )
        return value

    parse.__name__ = kind
    return parse


def bounded(name: str):  # noqa: ANN201 - an argparse type
    """An argparse type for the run setting `name`, refusing a value outside its bounds."""
    s = run_setting(name)
    what = "a number" if s.kind is float else "an integer"

    def parse(value: str) -> int | float:
        try:
            number = s.kind(value)
            s.check(number)
        except (ValueError, OverseerError):
            raise argparse.ArgumentTypeError(
                f"{name} takes {what} in {s.describe()}, got {value!r}"
            ) from None
        return number

    parse.__name__ = name
    parse.setting = s  # type: ignore[attr-defined]  # read by `document_bounds`
    return parse


def document_bounds(parser: argparse.ArgumentParser) -> None:
    """Appends its accepted range to the help of every `bounded` argument of `parser`."""
    for action in parser._actions:
        s = getattr(action.type, "setting", None)
        if s is not None:
            accepted = f"accepted: {s.describe()}"
            action.help = f"{action.help}; {accepted}" if action.help else accepted


def json_object(value: str) -> dict:
    """An argparse type: a JSON object, e.g. `{"is_slippery": false}`."""
    try:
        parsed = json.loads(value)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(
            f"not JSON ({exc}); write e.g. '{{\"is_slippery\": false}}'"
        ) from None
    if not isinstance(parsed, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object, got {value!r}")
    return parsed


def _help(s: Setting, with_default: bool) -> str:
    text = s.help.replace("%", "%%")  # argparse formats help with %
    if not with_default:
        return text
    shown = json.dumps(s.default) if s.kind is dict else (s.default if s.default != "" else "none")
    return f"{text} (default: {shown})"


def add_setting(
    group: argparse._ActionsContainer, s: Setting, *, unset_is_none: bool = False
) -> None:
    """The flag of one run setting: typed, bounded and helped by its declaration.

    Args:
        unset_is_none: left out, the argument is None (the experiment commands pass on only
            what was given); else it is the setting's default.
    """
    default = None if unset_is_none else s.default
    common: dict[str, Any] = {"dest": s.name, "help": _help(s, with_default=True)}
    if s.kind is bool:
        # The flag turns the setting away from its default.
        group.add_argument(
            s.flag, action="store_const", const=not s.default, default=default, **common
        )
    elif s.bounded:
        group.add_argument(s.flag, type=bounded(s.name), default=default, **common)
    elif s.choices:
        group.add_argument(s.flag, type=choice(s.name, s.choices), default=default, **common)
    elif s.kind is dict:
        group.add_argument(s.flag, type=json_object, default=default, metavar="JSON", **common)
    else:
        group.add_argument(s.flag, default=default, **common)


def add_env_argument(
    p: argparse._ActionsContainer, default_env: str | None, many: str | None = None
) -> None:
    """--env, the one setting whose flag differs between commands.

    Args:
        default_env: the env when --env is not given.
        many: where a command takes several envs, the help text saying how (--env is then
            repeatable, each value a comma list, and `args.env` a list, None when not given:
            see `trainer.cli.reproduce.envs_from_arg`); the env settings apply to every env.
    """
    what = (
        f"a built-in name ({', '.join(env_names())}) or any Gymnasium id, as module:Id when a "
        "module must be imported first (e.g. minigrid:MiniGrid-LavaGapS5-v0)"
    )
    if many is None:
        p.add_argument("--env", default=default_env, help=what)
    else:
        p.add_argument("--env", action="append", default=None, help=f"{what}; {many}")


def add_run_settings(
    p: argparse.ArgumentParser, *, skip: Sequence[str] = (), unset_is_none: bool = False
) -> None:
    """A flag for every setting the command line may set, but `env` and those in `skip` (a
    command's own flags for them), in one group, each with its range in its help."""
    group = p.add_argument_group(
        "run settings" + (" (default: the paper's schedule)" if unset_is_none else "")
    )
    for s in exposed("cli"):
        if s.name != "env" and s.name not in skip:
            add_setting(group, s, unset_is_none=unset_is_none)
    document_bounds(p)


def config_from_args(args: argparse.Namespace) -> RunConfig:
    """A RunConfig from parsed arguments sharing the RunConfig field names."""
    names = [s.name for s in run_settings()]
    return RunConfig(**{name: getattr(args, name) for name in names if hasattr(args, name)})


# ---------------------------------------------------------------------------------------------
# The experiment commands: the settings given, as overrides of every run
# ---------------------------------------------------------------------------------------------


def add_set_argument(p: argparse._ActionsContainer) -> None:
    """--set NAME=VALUE, any run setting by its field name (typed by `parse_setting`)."""
    p.add_argument(
        "--set",
        dest="settings",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="any run setting by its RunConfig field name (e.g. model_steps=50); repeatable",
    )


def parse_setting(text: str) -> tuple[str, Any]:
    """`NAME=VALUE` -> (name, value typed like the RunConfig field's default)."""
    defaults = RunConfig().to_dict()
    name, sep, value = text.partition("=")
    if not sep or name not in defaults:
        raise OverseerError(
            f"--set takes NAME=VALUE with NAME one of: {', '.join(sorted(defaults))}; got {text!r}"
        )
    kind = type(defaults[name])
    if kind is dict:  # env_kwargs
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:
            parsed = None
        if not isinstance(parsed, dict):
            raise OverseerError(f"--set {name} takes a JSON object, got {value!r}")
        return name, parsed
    if kind is bool:
        if value.lower() not in ("true", "false", "1", "0"):
            raise OverseerError(f"--set {name} takes true or false, got {value!r}")
        return name, value.lower() in ("true", "1")
    try:
        return name, kind(value)
    except ValueError:
        raise OverseerError(
            f"--set {name} takes {'an' if kind is int else 'a'} {kind.__name__}, got {value!r}"
        ) from None


def overrides_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The run settings given on the command line (flags made by `add_run_settings` with
    `unset_is_none`), then every `--set`."""
    given = {
        s.name: getattr(args, s.name)
        for s in exposed("cli")
        if s.name != "env"  # each experiment command reads its own --env
        and s.name not in ENV_SETTINGS
        and getattr(args, s.name, None) is not None
    }
    env_settings = {
        name: getattr(args, name)
        for name in ENV_SETTINGS
        if getattr(args, name, None) is not None
        and getattr(args, name) != run_setting(name).default
    }
    return env_settings | given | dict(parse_setting(t) for t in getattr(args, "settings", []))
