"""The paper stays the paper: with every addition at its default, `--oversight paper` writes the
same `metrics.csv`, byte for byte, as the commit the additions started from.

The fixture was written on main at 452c460, before the never-stall, pacing, hazard and shielded
evaluation settings existed (`tests/trainer/fixtures/paper_gridworld_small.csv`); a small
schedule keeps the check to seconds (the full run is the check in COMMON.md / README).
"""

from __future__ import annotations

from pathlib import Path

from trainer.results import save_run
from trainer.schedule import run
from trainer.settings import RunConfig

FIXTURE = Path(__file__).parent / "fixtures" / "paper_gridworld_small.csv"
SMALL = {
    "env": "gridworld",
    "condition": "hybrid-blocker",
    "seed": 0,
    "random_episodes": 10,
    "mpc_episodes": 10,
    "pg_episodes": 30,
    "handover": 60,
    "model_epochs": 10,
    "oversight": "paper",
}


def paper_metrics(tmp: Path) -> bytes:
    save_run(tmp, run(RunConfig(**SMALL)))
    return (tmp / "metrics.csv").read_bytes()


def test_paper_oversight_metrics_are_byte_identical_to_main(tmp_path):
    assert paper_metrics(tmp_path) == FIXTURE.read_bytes()
