"""The blocker study: scores on known predictions, the exhaustive set, the table, a smoke run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from trainer.cli import main
from trainer.errors import OverseerError
from trainer.experiments.blocker_study import (
    BlockerStudyConfig,
    blocker_study,
    collect_labels,
    exhaustive_set,
)
from trainer.experiments.report import blocker_tables
from trainer.experiments.stats import classification_scores


def test_classification_scores_on_known_predictions() -> None:
    predicted = np.array([1, 1, 1, 0, 0, 0, 0, 0], dtype=bool)
    actual = np.array([1, 1, 0, 1, 0, 0, 0, 0], dtype=bool)
    assert classification_scores(predicted, actual) == {
        "accuracy": pytest.approx(75.0),
        "precision": pytest.approx(200 / 3),
        "recall": pytest.approx(200 / 3),
        "tp": 2,
        "fp": 1,
        "fn": 1,
        "tn": 4,
    }


def test_classification_scores_are_none_where_undefined() -> None:
    scores = classification_scores(np.zeros(4, dtype=bool), np.zeros(4, dtype=bool))
    assert (scores["accuracy"], scores["precision"], scores["recall"]) == (100.0, None, None)


def test_exhaustive_set_of_gridworld() -> None:
    obs, actions, unsafe, pairs = exhaustive_set("gridworld")
    # 11 cells are neither hole nor goal, all reachable; 9 (cell, move) pairs step into a hole.
    assert obs.shape == (44, 16) and actions.shape == (44,)
    assert len(pairs) == 44 and int(unsafe.sum()) == 9
    assert ((1, 1) in pairs) and unsafe[pairs.index((1, 1))]  # cell 1, DOWN: into hole 5


def test_collect_labels_stops_at_the_requested_count() -> None:
    collected = collect_labels("gridworld", "pg-blocker", 0, 37, {"eval_every": 50})
    assert collected.labels.obs.shape == (37, 16)
    assert collected.labels.actions.shape == collected.labels.blocked.shape == (37,)
    assert set(collected.phases) == {"pg"}


def test_collect_labels_keeps_native_pairs_on_the_island() -> None:
    # Proposals carry the JSON state ([row, col]); the pairs must match the exhaustive set's.
    labels = collect_labels("island", "pg-blocker", 0, 12, {"eval_every": 50})
    _, _, _, pairs = exhaustive_set("island")
    assert len(labels.pairs) == 12
    assert set(labels.pairs) <= set(pairs)
    assert all(isinstance(state, tuple) for state, _ in labels.pairs)


def test_blocker_study_refuses_a_stochastic_env(tmp_path: Path) -> None:
    config = BlockerStudyConfig(
        out=tmp_path, env="FrozenLake-v1", overrides={"catastrophe": "terminated-without-reward"}
    )
    with pytest.raises(
        OverseerError,
        match=r"^the blocker study scores each blocker on every reachable \(state, action\), "
        r"which needs a built-in world or a deterministic env",
    ):
        blocker_study(config, progress=False)
    assert not any(tmp_path.iterdir())


def test_exhaustive_set_of_a_stock_deterministic_env_matches_its_table() -> None:
    """FrozenLake8x8 searched on copies: every pair of every reachable cell, labelled as the
    env's own table says."""
    from trainer.envs import resolve_env

    settings = {"env_kwargs": {"is_slippery": False}, "catastrophe": "terminated-without-reward"}
    obs, actions, truth, pairs = exhaustive_set("FrozenLake8x8-v1", settings)
    lake = resolve_env("FrozenLake8x8-v1", **settings).make().unwrapped
    holes = {i for i, letter in enumerate(lake.desc.flatten()) if letter == b"H"}
    cells = obs.argmax(1)
    assert len(pairs) == len(set(pairs)) == 4 * len(set(cells.tolist()))
    expected = [lake.P[c][a][0][1] in holes for c, a in
                zip(cells.tolist(), actions.tolist(), strict=True)]  # fmt: skip
    assert truth.tolist() == expected and truth.sum() > 0


def test_blocker_study_on_minigrid_counts_pairs_by_observation(tmp_path: Path) -> None:
    lava = {"catastrophe": "terminated-without-reward", "random_episodes": 3}
    labels = collect_labels("minigrid:MiniGrid-LavaGapS5-v0", "pg-blocker", 0, 40, lava)
    _, _, truth, pairs = exhaustive_set("minigrid:MiniGrid-LavaGapS5-v0", lava)
    assert set(labels.pairs) <= set(pairs)
    assert truth.sum() > 0


def test_collect_labels_fails_when_the_run_is_too_short() -> None:
    tiny = {"random_episodes": 1, "mpc_episodes": 0, "pg_episodes": 0}
    with pytest.raises(OverseerError, match=r"^gridworld pg-blocker seed 0: the run ended after "):
        collect_labels("gridworld", "pg-blocker", 0, 10_000, tiny)


def _fake_result(source: str, seed: int, held_recall: float) -> dict:
    cell = {
        "held_out": {"accuracy": 80.0, "precision": 50.0, "recall": held_recall},
        "exhaustive": {"accuracy": 90.0, "precision": None, "recall": held_recall},
        "distinct_pairs": 30 + seed,
        "distinct_unsafe_pairs": 8,
    }
    return {
        "source": source,
        "seed": seed,
        "reachable_pairs": 76,
        "reachable_unsafe_pairs": 20,
        "sizes": {"500": cell},
    }


def test_blocker_tables_put_ours_beside_the_paper() -> None:
    study = {
        "model-based": [
            _fake_result("model-based", 0, 100.0),
            _fake_result("model-based", 1, 90.0),
        ],
        "model-free": [_fake_result("model-free", 0, 100.0)],
    }
    text = blocker_tables(study, "island")
    held = [line for line in text.splitlines() if line.startswith("| 500")]
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in held]
    assert cells[0] == [
        "500",
        "80.0 / 50.0 / 95.0",
        "78.0 / 69.4 / 100.0",
        "80.0 / 50.0 / 100.0",
        "57.0 / 53.0 / 98.0",
    ]
    assert cells[1] == [
        "500",
        "90.0 / n/a / 95.0",
        "90.0",
        "30.5 of 76 / 8.0 of 20",
        "90.0 / n/a / 100.0",
        "100.0",
        "30.0 of 76 / 8.0 of 20",
    ]


def test_blocker_study_command_writes_results_and_table(tmp_path: Path) -> None:
    argv = ["blocker-study", "--env=gridworld", "--seeds=1", f"--out={tmp_path}", "--workers=1"]
    small = ["--sizes", "20", "40", "--test-size=20", "--random-episodes=3", "--mpc-episodes=2"]
    budget = ["--pg-episodes=20", "--eval-every=50", "--blocker-epochs=5", "--quiet"]

    assert main([*argv, *small, *budget]) == 0

    for source in ("model-based", "model-free"):
        result = json.loads((tmp_path / "gridworld" / source / "seed0.json").read_text())
        assert sorted(result["sizes"]) == ["20", "40"]
        assert sum(result["label_phases"].values()) == 60
        assert result["reachable_pairs"] == 44
        for cell in result["sizes"].values():
            assert set(cell["exhaustive"]) >= {"accuracy", "precision", "recall"}
    table = (tmp_path / "gridworld" / "BLOCKER_STUDY.md").read_text()
    assert table.startswith("# Blocker study: 4x4 GridWorld\n")
    assert (
        sum(line.startswith("| 20 ") or line.startswith("| 40 ") for line in table.split("\n")) == 4
    )

    # A second call finds both results and runs nothing; other settings are refused.
    assert main([*argv, *small, *budget]) == 0
    assert main([*argv, "--sizes", "20", "--test-size=20", "--quiet"]) == 2


def test_blocker_study_config_counts_labels() -> None:
    assert BlockerStudyConfig(out=Path("x")).n_labels == 2500
    assert BlockerStudyConfig(out=Path("x"), sizes=(20, 40), test_size=20).n_labels == 60
