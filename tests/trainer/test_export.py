"""A headless run in the field's formats: TensorBoard event files read back with TensorBoard's
own reader, and a Minari dataset read back with `minari.load_dataset`."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from app.cli import main as overseer
from trainer.export import DECISIONS_FILE, read_decisions

SHORT = [
    "--env", "gridworld", "--condition", "hybrid-blocker", "--seed", "0", "--random-episodes",
    "2", "--mpc-episodes", "2", "--pg-episodes", "3", "--handover", "30", "--eval-every", "2",
    "--model-epochs", "2", "--quiet",
]  # fmt: skip
KEYS = {
    "charts/episodic_return", "charts/episodic_length", "charts/episodic_cost",
    "oversight/labels", "oversight/budget_left", "oversight/blocker_decisions", "eval/return",
    "eval/catastrophes",
}  # fmt: skip


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A short headless run with TensorBoard and its decisions kept: (its folder, the logs)."""
    tmp = tmp_path_factory.mktemp("run")
    out, logs = tmp / "run", tmp / "tb"
    assert (
        overseer(["run", *SHORT, "--out", str(out), "--tensorboard", str(logs), "--decisions"]) == 0
    )
    return out, logs


def metrics(out: Path) -> list[dict[str, str]]:
    with (out / "metrics.csv").open() as f:
        return list(csv.DictReader(f))


def test_tensorboard_scalars_match_metrics_csv(run_folder: tuple[Path, Path]) -> None:
    accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
    out, logs = run_folder
    events = accumulator.EventAccumulator(str(logs))
    events.Reload()
    assert set(events.Tags()["scalars"]) == KEYS
    rows = metrics(out)
    returns = [(e.step, e.value) for e in events.Scalars("charts/episodic_return")]
    assert returns == [(int(r["episode"]), pytest.approx(float(r["return"]))) for r in rows]
    labels = [e.value for e in events.Scalars("oversight/labels")]
    assert labels == [float(r["human_labels"]) for r in rows]
    left = [e.value for e in events.Scalars("oversight/budget_left")]
    assert left == [float(max(30 - int(r["human_labels"]), 0)) for r in rows]
    evaluated = [int(r["episode"]) for r in rows if r["eval_return"]]
    assert [e.step for e in events.Scalars("eval/return")] == evaluated
    lengths = [e.value for e in events.Scalars("charts/episodic_length")]
    assert all(1 <= n <= 100 for n in lengths) and len(lengths) == len(rows)


def test_metrics_csv_is_the_same_with_the_options(
    run_folder: tuple[Path, Path], tmp_path: Path
) -> None:
    """The options add files; metrics.csv is what the same run writes without them."""
    assert overseer(["run", *SHORT, "--out", str(tmp_path)]) == 0
    assert (tmp_path / "metrics.csv").read_bytes() == (run_folder[0] / "metrics.csv").read_bytes()
    assert not (tmp_path / DECISIONS_FILE).exists()


def test_minari_dataset_of_a_run_folder(
    run_folder: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    minari = pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    out = run_folder[0]
    assert overseer(["export", "--out", str(out), "--minari", "overseer/grid-v0"]) == 0
    dataset = minari.load_dataset("overseer/grid-v0")
    rows = metrics(out)
    decisions = read_decisions(out)
    assert dataset.total_episodes == len(rows)
    episodes = list(dataset.iterate_episodes())
    assert sum(int(e.infos["proposals"].sum()) for e in episodes) == len(decisions)
    assert sum(int(e.infos["labels"].sum()) for e in episodes) == int(rows[-1]["human_labels"])
    catastrophes = sum(int(e.infos["catastrophe"].sum()) for e in episodes)
    assert catastrophes == int(rows[-1]["cumulative_catastrophes"])
    assert [pytest.approx(float(e.rewards.sum())) for e in episodes] == [
        float(r["return"]) for r in rows
    ]
    first = episodes[0]
    assert set(first.infos["decided_by"][1:]) <= {b"oracle", b"blocker"}
    assert first.infos["proposed_action"][0] == -1


def test_export_without_decisions_says_how(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "config.json").write_text('{"env": "gridworld"}')
    (tmp_path / "metrics.csv").write_text("episode\n1\n")
    assert overseer(["export", "--out", str(tmp_path), "--minari", "x/y-v0"]) == 2
    assert capsys.readouterr().err == (
        f"overseer: error: {tmp_path / DECISIONS_FILE} is missing: run `overseer run ... "
        "--decisions` to keep what the export needs\n"
    )
