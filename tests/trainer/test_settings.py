"""Each run setting is declared once (`trainer.settings`), and every command offers what its
declaration says: a flag per setting the command line may set, with the declared range."""

from __future__ import annotations

import argparse
from dataclasses import fields

import pytest

from trainer.cli import build_parser
from trainer.cli.arguments import config_from_args, overrides_from_args
from trainer.cli.blocker_study import SET_BY_THE_STUDY
from trainer.cli.reproduce import PLANNED
from trainer.settings import (
    EXPOSURES,
    SURFACES,
    RunConfig,
    Setting,
    exposed,
    run_setting,
    run_settings,
)


def command(name: str) -> argparse.ArgumentParser:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def flags(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    """dest -> the action of every flag that names a run setting."""
    names = {s.name for s in run_settings()}
    return {a.dest: a for a in parser._actions if a.dest in names}


def test_every_field_is_declared_with_its_exposure_and_help() -> None:
    assert [s.name for s in run_settings()] == [f.name for f in fields(RunConfig)]
    for f in fields(RunConfig):
        assert f.metadata["exposure"] in EXPOSURES, f.name
    for s in run_settings():
        assert s.help, f"{s.name} has no docstring"
        assert s.exposure <= set(SURFACES), s.name
        if "api" not in s.exposure:
            assert s.why, f"{s.name}: say why the API may not set it"


def test_every_default_lies_in_its_range_and_choices() -> None:
    for s in run_settings():
        if s.bounded:
            s.check(s.default)
        if s.choices:
            assert s.default in s.choices, s.name


def command_settings(name: str) -> list[Setting]:
    """The settings command `name` offers as flags of their own (`env` is every command's)."""
    skip = {"run": (), "reproduce": PLANNED, "blocker-study": SET_BY_THE_STUDY}[name]
    return [s for s in exposed("cli") if s.name != "env" and s.name not in skip]


@pytest.mark.parametrize("name", ["run", "reproduce", "blocker-study"])
def test_every_command_line_setting_is_a_flag_with_its_range(name: str) -> None:
    parser = command(name)
    found = flags(parser)
    wanted = command_settings(name)
    assert sorted(set(found) - {"env"}) == sorted(s.name for s in wanted)
    for s in wanted:
        action = found[s.name]
        assert action.option_strings == [s.flag], s.name
        declared = getattr(action.type, "setting", None)
        assert declared == (s if s.bounded else None), s.name
        assert s.help.replace("%", "%%") in action.help, s.name


def test_the_experiment_commands_offer_every_setting_but_the_ones_they_plan() -> None:
    assert PLANNED == ("condition", "seed")
    assert set(flags(command("run"))) == {s.name for s in exposed("cli")}


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--out=x", "--handover=0"], "handover takes an integer in 1..1000000, got '0'"),
        (
            ["reproduce", "--out=x", "--label-budget=0"],
            "label_budget takes an integer in 1..1000000, got '0'",
        ),
        (
            ["reproduce", "--out=x", "--oversight=lazy"],
            "unknown oversight 'lazy'; choose one of: paper, active",
        ),
        (
            ["run", "--out=x", "--think-ms=-1"],
            "think_ms takes a number in 0..3.6e+06, got '-1'",
        ),
        (
            ["blocker-study", "--out=x", "--trust-below=2"],
            "trust_below takes a number in 0..1 (0: every unsure proposal is refused once the "
            "budget is spent), got '2'",
        ),
    ],
)
def test_every_command_refuses_a_setting_out_of_its_range(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        build_parser().parse_args(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_run_takes_every_setting_into_its_config() -> None:
    args = build_parser().parse_args(
        ["run", "--out=x", "--model-restarts=3", "--no-block-after-catastrophe", "--threads=2"]
    )
    config = config_from_args(args)
    assert (config.model_restarts, config.block_after_catastrophe, config.threads) == (3, False, 2)
    assert config_from_args(build_parser().parse_args(["run", "--out=x"])) == RunConfig()


def test_experiment_commands_pass_on_only_what_was_given() -> None:
    argv = ["reproduce", "--out=x", "--max-steps=0", "--think-ms=10", "--no-learn-from-blocks"]
    args = build_parser().parse_args([*argv, "--set", "gamma=0.5"])
    # --max-steps 0 is the default: left out, so results stored without it still match.
    assert overrides_from_args(args) == {"think_ms": 10.0, "learn_from_blocks": False, "gamma": 0.5}


def test_a_setting_out_of_range_is_refused_by_the_config() -> None:
    with pytest.raises(Exception, match=r"^handover must be in 1\.\.1000000, got 0$"):
        RunConfig(handover=0).validate()
    assert run_setting("max_steps").describe() == "0..100000 (0: the env's time limit, else 500)"


@pytest.mark.parametrize(("stored", "read"), [(0, "off"), (3, "on"), ("auto", "auto")])
def test_a_run_stored_when_ask_recurring_was_a_count_still_loads(stored, read) -> None:
    """Runs and `--out` folders from before 2026-12-24 kept `ask_recurring` as a count (0: off);
    they load as the switch that now holds the same choice."""
    config = RunConfig.from_dict(RunConfig().to_dict() | {"ask_recurring": stored})
    config.validate()
    assert config.ask_recurring == read
