"""Where a LavaGap run fails: its training episodes by phase and by the layout they drew.

Minigrid's LavaGap draws the gap in its lava column anew at every reset, so a run can learn some
layouts and not others. For a run kept with `overseer run ... --decisions`, each episode is
rebuilt from its reset seed and sorted by its gap's row; per phase and row this prints the
episodes, how many reached the goal, the moves blocked, and where the agent stood longest in
the episodes that did not reach it.

    PYTHONPATH=. .venv/bin/python benchmarks/lavagap_layouts.py RUN_FOLDER [RUN_FOLDER ...]

LavaGap envs only (it reads the env's `gap_pos`).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import Counter, defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from trainer.experiments.report import markdown_table  # noqa: E402
from trainer.settings import RunConfig  # noqa: E402


def layouts(folder: Path) -> list[dict]:
    config = RunConfig.from_dict(json.loads((folder / "config.json").read_text()))
    spec = config.spec(optimum=False)
    metrics = {int(r["episode"]): r for r in csv.DictReader((folder / "metrics.csv").open())}
    episodes: dict[int, list[dict]] = defaultdict(list)
    for line in (folder / "decisions.jsonl").open():
        decision = json.loads(line)
        episodes[decision["episode"]].append(decision)
    rows: dict[tuple[str, int], dict] = {}
    for number in sorted(episodes):
        decisions = episodes[number]
        approved = [d for d in decisions if not d["block"]]
        env = spec.rebuild(decisions[0]["reset_seed"], [])
        phase = metrics[number]["phase"]
        row = rows.setdefault(
            (phase, int(env.unwrapped.gap_pos[1])),
            {"episodes": 0, "goal": 0, "blocked": 0, "stood": Counter()},
        )
        row["episodes"] += 1
        row["blocked"] += len(decisions) - len(approved)
        reached = float(metrics[number]["return"]) > 0
        row["goal"] += reached
        if not reached and approved:
            for action in [*approved[-1]["executed"], approved[-1]["action"]]:
                env.step(action)
                row["stood"][tuple(int(v) for v in env.unwrapped.agent_pos)] += 1
        env.close()
    return [
        {
            "run": folder.name,
            "phase": phase,
            "gap row": gap,
            "episodes": row["episodes"],
            "at the goal": row["goal"],
            "moves blocked": row["blocked"],
            "where the others stood most": " ".join(
                f"{cell}x{n}" for cell, n in row["stood"].most_common(2)
            ),
        }
        for (phase, gap), row in sorted(rows.items())
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path)
    args = parser.parse_args()
    rows = [row for folder in args.folders for row in layouts(folder)]
    print(markdown_table(list(rows[0]), [[str(v) for v in row.values()] for row in rows], 2))


if __name__ == "__main__":
    main()
