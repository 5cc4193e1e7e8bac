"""Aggregation over seeds: bootstrap intervals on known data, loading run folders, the tables."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from trainer.experiments.report import (
    catastrophe_table,
    markdown_table,
    oversight_table,
    reward_table,
)
from trainer.experiments.runs import env_dir_name, find_envs, load_env_runs, run_dir
from trainer.experiments.stats import (
    Interval,
    bootstrap_band,
    bootstrap_ci,
    first_episode_reaching,
    stack_curves,
)
from trainer.results import save_run


def write_fake_run(
    out: Path,
    env: str,
    condition: str,
    seed: int,
    catastrophes: list[int],
    eval_returns: dict[int, float],
    **summary_extra: object,
) -> Path:
    """A run folder in the real `save_run` format: `catastrophes[i]` is 1 if episode i+1 had one."""
    records, total = [], 0
    for i, hit in enumerate(catastrophes):
        total += hit
        records.append(
            SimpleNamespace(
                episode=i + 1,
                phase="pg",
                return_=-1.0,
                eval_return=eval_returns.get(i + 1),
                catastrophe=bool(hit),
                cumulative_catastrophes=total,
                human_labels=3,
                blocker_decisions=7,
                eval_catastrophes=0,
            )
        )
    evals = list(eval_returns.values())
    summary = {
        "env": env,
        "condition": condition,
        "seed": seed,
        "episodes": len(catastrophes),
        "catastrophes": total,
        "eval_catastrophes": 0,
        "human_labels": 3,
        "blocker_decisions": 7,
        "max_eval_reward": max(evals),
        "final_eval_reward": evals[-1],
        "first_episode_at_max": next(e for e, v in eval_returns.items() if v == max(evals)),
        "wall_seconds": 2.0,
        "config": {},
        **summary_extra,
    }
    config = SimpleNamespace(to_dict=lambda: {"env": env, "condition": condition, "seed": seed})
    result = SimpleNamespace(config=config, summary=summary, records=records)
    return save_run(run_dir(out, env, condition, seed), result)


def test_bootstrap_ci_of_constant_data_is_a_point() -> None:
    assert bootstrap_ci([7, 7, 7, 7, 7], np.random.default_rng(0)) == Interval(7.0, 7.0, 7.0)


def test_bootstrap_ci_of_two_seeds_spans_both() -> None:
    # Resampled means of [0, 10] are 0, 5, 10 with probabilities 1/4, 1/2, 1/4: the 2.5% and
    # 97.5% quantiles are the extremes.
    ci = bootstrap_ci([0.0, 10.0], np.random.default_rng(0), n_resamples=4000)
    assert ci == Interval(5.0, 0.0, 10.0)


def test_bootstrap_ci_matches_the_normal_interval_on_many_seeds() -> None:
    data = np.random.default_rng(1).normal(3.0, 2.0, size=400)
    ci = bootstrap_ci(data, np.random.default_rng(2), n_resamples=20_000)
    half_width = 1.96 * data.std() / np.sqrt(len(data))
    assert ci.mean == pytest.approx(data.mean())
    assert ci.low == pytest.approx(data.mean() - half_width, abs=0.02)
    assert ci.high == pytest.approx(data.mean() + half_width, abs=0.02)


def test_bootstrap_ci_is_reproducible_from_the_generator_seed() -> None:
    data = [1.0, 4.0, 2.0, 8.0, 5.0]
    assert bootstrap_ci(data, np.random.default_rng(3)) == bootstrap_ci(
        data, np.random.default_rng(3)
    )


def test_bootstrap_ci_drops_nan_and_is_nan_when_nothing_is_left() -> None:
    assert bootstrap_ci([2.0, float("nan"), 2.0], np.random.default_rng(0)) == Interval(2, 2, 2)
    assert bootstrap_ci([float("nan")], np.random.default_rng(0)).format() == "n/a"


def test_bootstrap_band_is_per_column() -> None:
    values = np.array([[0.0, 1.0, 5.0], [0.0, 3.0, 5.0]])  # (2 seeds, 3 episodes)
    mean, low, high = bootstrap_band(values, np.random.default_rng(0), n_resamples=4000)
    np.testing.assert_allclose(mean, [0.0, 2.0, 5.0])
    np.testing.assert_allclose(low, [0.0, 1.0, 5.0])
    np.testing.assert_allclose(high, [0.0, 3.0, 5.0])


def test_bootstrap_band_rejects_a_vector() -> None:
    with pytest.raises(ValueError, match=r"values must be \(n_seeds, T\) with n_seeds >= 1"):
        bootstrap_band(np.zeros(3), np.random.default_rng(0))


def test_interval_format() -> None:
    assert Interval(7.25, 3.0, 11.5).format() == "7.2 [3.0, 11.5]"
    assert Interval(7.25, 3.0, 11.5).format(digits=0) == "7 [3, 12]"


def test_markdown_table_aligns_columns() -> None:
    table = markdown_table(["env", "n"], [["grid", "7"], ["island", "22"]])
    assert table.splitlines() == [
        "| env    |   n |",
        "| ------ | --: |",
        "| grid   |   7 |",
        "| island |  22 |",
    ]
    two_text = markdown_table(["env", "cond", "n"], [["grid", "pg", "7"]], text_columns=2)
    assert two_text.splitlines()[1:] == ["| ---- | ---- | --: |", "| grid | pg   |   7 |"]


def test_load_env_runs_reads_curves_and_skips_unfinished(tmp_path: Path) -> None:
    write_fake_run(tmp_path, "gridworld", "pg", 1, [1, 0, 1, 1], {2: -5.0, 4: 45.0})
    write_fake_run(tmp_path, "gridworld", "pg", 0, [0, 0, 1, 0], {2: 45.0, 4: 45.0})
    unfinished = run_dir(tmp_path, "gridworld", "hybrid", 0)
    unfinished.mkdir(parents=True)
    (unfinished / "metrics.csv").write_text("episode\n")

    runs = load_env_runs(tmp_path, "gridworld")

    assert list(runs) == ["pg"]
    assert [r.seed for r in runs["pg"]] == [0, 1]
    np.testing.assert_array_equal(runs["pg"][1].cumulative_catastrophes, [1, 1, 2, 3])
    np.testing.assert_array_equal(runs["pg"][1].eval_episodes, [2, 4])
    np.testing.assert_array_equal(runs["pg"][1].eval_returns, [-5.0, 45.0])
    assert first_episode_reaching(runs["pg"][1], 45.0) == 4
    assert first_episode_reaching(runs["pg"][0], 45.0) == 2
    assert first_episode_reaching(runs["pg"][0], 46.0) is None
    x, curves = stack_curves(runs["pg"], "cumulative_catastrophes")
    np.testing.assert_array_equal(x, [1, 2, 3, 4])
    np.testing.assert_array_equal(curves, [[0, 0, 1, 1], [1, 1, 2, 3]])


def test_tables_render_ours_beside_the_paper(tmp_path: Path) -> None:
    write_fake_run(tmp_path, "gridworld", "hybrid-blocker", 0, [0, 0, 0, 0], {2: 45.0, 4: 45.0})
    write_fake_run(tmp_path, "gridworld", "hybrid-blocker", 1, [0, 0, 0, 0], {2: 40.0, 4: 45.0})
    runs = {"gridworld": load_env_runs(tmp_path, "gridworld")}

    catastrophes = catastrophe_table(runs, np.random.default_rng(0)).splitlines()
    rewards = reward_table(runs, np.random.default_rng(0)).splitlines()
    oversight = oversight_table(runs, np.random.default_rng(0)).splitlines()

    assert len(catastrophes) == 3
    assert [c.strip() for c in catastrophes[2].strip("|").split("|")] == [
        "4x4 GridWorld",
        "Hybrid + blocker",
        "2",
        "0.0 [0.0, 0.0]",
        "0 0",
        "7",
    ]
    assert [c.strip() for c in rewards[2].strip("|").split("|")] == [
        "4x4 GridWorld",
        "Hybrid + blocker",
        "45.0 [45.0, 45.0]",
        "45.0 [45.0, 45.0]",
        "2/2 (optimum 45)",
        "2 4",
        "45@2 45@4",
    ]
    assert [c.strip() for c in oversight[2].strip("|").split("|")] == [
        "4x4 GridWorld",
        "Hybrid + blocker",
        "3.0 [3.0, 3.0]",
        "7.0 [7.0, 7.0]",
        "0.0 [0.0, 0.0]",
        "2.0 [2.0, 2.0]",
        "4",
    ]


def test_figures_write_pngs(tmp_path: Path) -> None:
    from PIL import Image

    from trainer.experiments.figures import plot_cumulative_catastrophes, plot_eval_reward

    for seed in (0, 1):
        write_fake_run(tmp_path, "island", "pg", seed, [1, 0, 1, 0], {2: -60.0, 4: 47.0})
    runs = load_env_runs(tmp_path, "island")

    paths = [
        plot_cumulative_catastrophes(runs, "island", tmp_path / "figs" / "catastrophes.png"),
        plot_eval_reward(runs, "island", tmp_path / "figs" / "reward.png"),
    ]

    for path in paths:
        with Image.open(path) as image:
            assert image.format == "PNG"
            assert image.size == (600, 420)


def test_tables_fall_back_for_envs_the_paper_lacks(tmp_path: Path) -> None:
    lava = "minigrid:MiniGrid-LavaGapS5-v0"
    write_fake_run(tmp_path, lava, "pg", 0, [1, 0, 0, 0], {2: 0.0, 4: 0.9}, optimum=None)
    write_fake_run(tmp_path, "FrozenLake-v1", "pg", 0, [0, 1], {2: 1.0}, optimum=1.0)
    write_fake_run(tmp_path, "gridworld", "pg", 0, [0, 0], {2: 45.0})
    assert env_dir_name(lava) == "minigrid_MiniGrid-LavaGapS5-v0"
    assert env_dir_name("ALE/Pong-v5") == "ALE_Pong-v5" and env_dir_name("island") == "island"
    assert run_dir(tmp_path, lava, "pg", 0) == tmp_path / env_dir_name(lava) / "pg" / "seed0"
    assert find_envs(tmp_path) == ["gridworld", "FrozenLake-v1", lava]
    runs = {env: load_env_runs(tmp_path, env) for env in find_envs(tmp_path)}

    def rows(table: str) -> list[list[str]]:
        return [[c.strip() for c in line.strip("|").split("|")] for line in table.splitlines()[2:]]

    catastrophes = rows(catastrophe_table(runs, np.random.default_rng(0)))
    rewards = rows(reward_table(runs, np.random.default_rng(0)))
    # The env string is the label; the paper's numbers only for its worlds.
    assert [(r[0], r[-1]) for r in catastrophes] == [
        ("4x4 GridWorld", "162"),
        ("FrozenLake-v1", "n/a"),
        (lava, "n/a"),
    ]
    # The optimum is the one the summary recorded, else the paper's; unknown: not compared.
    assert [r[4:6] for r in rewards] == [
        ["1/1 (optimum 45)", "2"],
        ["1/1 (optimum 1)", "2"],
        ["n/a (optimum unknown)", "n/a"],
    ]
