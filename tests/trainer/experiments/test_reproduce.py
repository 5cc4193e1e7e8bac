"""`overseer reproduce` on a tiny budget: the files it writes, resuming, refusing mixed settings."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from PIL import Image

from trainer.cli import main
from trainer.cli.arguments import parse_setting
from trainer.cli.reproduce import envs_from_arg
from trainer.errors import OverseerError, UnknownChoiceError
from trainer.experiments.reproduce import ReproduceConfig, plan_runs, reproduce
from trainer.experiments.runs import run_dir
from trainer.settings import CONDITIONS

TINY = {
    "random_episodes": 2,
    "mpc_episodes": 2,
    "pg_episodes": 2,
    "handover": 10,
    "eval_every": 2,
    "model_epochs": 5,
    "model_steps": 20,
    "refit_epochs": 2,
    "bc_epochs": 5,
    "blocker_epochs": 5,
}
"""A budget that exercises every phase, the handover and the blocker in a second or two a run."""
TINY_FLAGS = [
    "--random-episodes=2",
    "--mpc-episodes=2",
    "--pg-episodes=2",
    "--handover=10",
    "--eval-every=2",
]


def test_plan_runs_puts_the_slow_runs_first() -> None:
    config = ReproduceConfig(out=Path("unused"), seeds=1, overrides=TINY)
    planned = [(c.env, c.condition) for c in plan_runs(config)]
    assert planned == [
        ("island", "hybrid"),
        ("island", "hybrid-blocker"),
        ("island", "pg"),
        ("island", "pg-blocker"),
        ("gridworld", "hybrid"),
        ("gridworld", "hybrid-blocker"),
        ("gridworld", "pg"),
        ("gridworld", "pg-blocker"),
    ]


def test_plan_runs_rejects_an_unknown_condition() -> None:
    config = ReproduceConfig(out=Path("unused"), conditions=("pg", "ppo"))
    with pytest.raises(UnknownChoiceError, match="unknown condition 'ppo'; choose one of: pg, "):
        plan_runs(config)


def test_reproduce_command_writes_runs_report_and_figures(tmp_path: Path) -> None:
    out = tmp_path / "repro"
    argv = ["reproduce", "--env=gridworld", "--seeds=2", f"--out={out}", "--workers=2"]
    fast = ["--set=model_steps=20", "--set=bc_epochs=5", "--set", "blocker_epochs=5", "--quiet"]

    assert main([*argv, *TINY_FLAGS, *fast]) == 0

    for condition in CONDITIONS:
        for seed in (0, 1):
            folder = run_dir(out, "gridworld", condition, seed)
            summary = json.loads((folder / "summary.json").read_text())
            assert (summary["condition"], summary["seed"], summary["episodes"]) == (
                condition,
                seed,
                6,
            )
            assert (folder / "metrics.csv").read_text().count("\n") == 7  # header + 6 episodes
            stored = json.loads((folder / "config.json").read_text())
            assert (stored["pg_episodes"], stored["model_steps"], stored["bc_epochs"]) == (2, 20, 5)
    for name in ("gridworld_cumulative_catastrophes.png", "gridworld_eval_reward.png"):
        with Image.open(out / "figures" / name) as image:
            assert image.format == "PNG"
    rows = [
        [c.strip() for c in line.strip("|").split("|")]
        for line in (out / "REPORT.md").read_text().splitlines()
        if line.startswith("| 4x4 GridWorld |")
    ]
    # Three tables (catastrophes, reward, oversight), four conditions each.
    assert len(rows) == 12
    assert [r[1:3] for r in rows[:4]] == [
        ["PG", "2"],
        ["PG + blocker", "2"],
        ["Hybrid", "2"],
        ["Hybrid + blocker", "2"],
    ]
    [timing] = json.loads((out / "timing.json").read_text())
    assert (timing["planned_runs"], timing["ran"], timing["skipped_finished"]) == (8, 8, 0)
    assert timing["command"] == " ".join(["overseer", *argv, *TINY_FLAGS, *fast])


def test_reproduce_resumes_and_refuses_other_settings(tmp_path: Path) -> None:
    config = ReproduceConfig(
        out=tmp_path, envs=("gridworld",), seeds=1, conditions=("pg", "hybrid"), overrides=TINY
    )
    config.workers = 1
    first = reproduce(config, progress=False)
    summary = run_dir(tmp_path, "gridworld", "pg", 0) / "summary.json"
    written = summary.stat().st_mtime_ns

    again = reproduce(config, progress=False)

    assert (first["ran"], again["ran"], again["skipped_finished"]) == (2, 0, 2)
    assert summary.stat().st_mtime_ns == written
    assert len(json.loads((tmp_path / "timing.json").read_text())) == 2

    config.overrides = {**TINY, "pg_episodes": 3}
    with pytest.raises(OverseerError, match=r"holds a finished run made with other settings "):
        reproduce(config, progress=False)


def test_reproduce_command_rejects_zero_seeds(tmp_path: Path, capsys) -> None:
    assert main(["reproduce", "--seeds=0", f"--out={tmp_path}"]) == 2
    assert capsys.readouterr().err == "overseer: error: --seeds must be >= 1, got 0\n"


def test_parse_setting_types_the_value_like_the_field() -> None:
    assert parse_setting("model_steps=50") == ("model_steps", 50)
    assert parse_setting("pg_lr=0.01") == ("pg_lr", 0.01)
    assert parse_setting("learn_from_blocks=false") == ("learn_from_blocks", False)


def test_parse_setting_rejects_unknown_names_and_bad_values() -> None:
    with pytest.raises(OverseerError, match=r"^--set takes NAME=VALUE with NAME one of: ") as e:
        parse_setting("lr=0.1")
    named = str(e.value).split("one of: ")[1].split("; got")[0].split(", ")
    assert named == sorted(named) and {"bc_epochs", "ask_when_unseen", "pg_lr"} <= set(named)
    assert str(e.value).endswith("got 'lr=0.1'")
    with pytest.raises(OverseerError, match=r"^--set model_steps takes an int, got 'many'$"):
        parse_setting("model_steps=many")


def test_envs_from_arg_takes_repeats_comma_lists_and_all() -> None:
    assert envs_from_arg(None) == envs_from_arg(["all"]) == ("gridworld", "island")
    assert envs_from_arg(["FrozenLake-v1,gridworld", "island", "gridworld"]) == (
        "FrozenLake-v1",
        "gridworld",
        "island",
    )
    assert envs_from_arg(["all, minigrid:MiniGrid-LavaGapS5-v0"]) == (
        "gridworld",
        "island",
        "minigrid:MiniGrid-LavaGapS5-v0",
    )
    with pytest.raises(OverseerError, match=r"^--env names no env"):
        envs_from_arg([" , "])


def test_parse_setting_reads_env_kwargs_as_json() -> None:
    assert parse_setting('env_kwargs={"is_slippery": false}') == (
        "env_kwargs",
        {"is_slippery": False},
    )
    with pytest.raises(OverseerError, match=r"^--set env_kwargs takes a JSON object, got '\[1\]'$"):
        parse_setting("env_kwargs=[1]")


def test_reproduce_command_runs_a_gymnasium_env(tmp_path: Path) -> None:
    argv = ["reproduce", "--env=FrozenLake-v1", '--env-kwargs={"is_slippery": false}']
    argv += ["--catastrophe=terminated-without-reward", "--seeds=1", "--conditions", "pg"]
    argv += [f"--out={tmp_path}", "--workers=1", *TINY_FLAGS, "--quiet"]

    assert main(argv) == 0

    stored = json.loads((run_dir(tmp_path, "FrozenLake-v1", "pg", 0) / "config.json").read_text())
    assert (stored["env"], stored["env_kwargs"], stored["catastrophe"]) == (
        "FrozenLake-v1",
        {"is_slippery": False},
        "terminated-without-reward",
    )
    report = (tmp_path / "REPORT.md").read_text()
    assert "## FrozenLake-v1\n" in report
    assert "figures/FrozenLake-v1_eval_reward.png" in report
    [reward_row] = [
        [c.strip() for c in line.strip("|").split("|")]
        for line in report.splitlines()
        if line.startswith("| FrozenLake-v1 ") and "(optimum" in line
    ]
    assert reward_row[4].endswith("/1 (optimum 1)")  # the spec's optimum, from the summary


def test_reproduce_command_refuses_an_env_it_cannot_build(tmp_path: Path, capsys) -> None:
    assert main(["reproduce", "--env=gridworld,pong", f"--out={tmp_path}", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("overseer: error: cannot build env 'pong': NameNotFound")
    assert not any(tmp_path.iterdir())  # refused before any run
