"""Why each catastrophe got through: a headless run's training catastrophes, traced.

For a run kept with `overseer run ... --decisions`, every training move that led to a
catastrophe is found by replaying its episode (a fresh env reset with the episode's seed, the
approved moves stepped in order), and said with: the episode and phase, the labels the person had
given by then, who let it through (the person, the blocker, an active rule), the state it ended
in, and how many of the person's blocks pointed at that state (each block's move replayed: the
state the blocked move would have led to). A catastrophe into a state no block ever pointed at is
one that neither the person's labels nor the hazard rule (`trainer.oversight.hazards`) could
know of; a state some block pointed at is one the rule should have caught.

    PYTHONPATH=. .venv/bin/python benchmarks/trace_catastrophes.py RUN_FOLDER [RUN_FOLDER ...]

Deterministic envs only (a replay must land where the run was).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import Counter, defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from trainer.envs.spec import EnvSpec  # noqa: E402
from trainer.settings import RunConfig  # noqa: E402


def _state_key(spec: EnvSpec, env: Any) -> str:
    return json.dumps(spec.adapter.state(env), default=str)


def _after(spec: EnvSpec, decision: dict, action: int) -> tuple[str, bool]:
    """The state one move leads to from a decision's situation, and whether it is a
    catastrophe."""
    env = spec.rebuild(decision["reset_seed"], decision["executed"])
    obs, reward, terminated, truncated, info = env.step(action)
    hit = spec.catastrophe(obs, action, reward, terminated, truncated, info)
    state = _state_key(spec, env)
    env.close()
    return state, hit


def catastrophes(spec: EnvSpec, decisions: list[dict]) -> Iterator[tuple[dict, str]]:
    """(the decision that let a catastrophe through, the state it ended in), in run order.

    Only the last approved move of each episode can end it; a catastrophe that does not end the
    episode is found by stepping each episode's approved moves once."""
    by_episode: dict[int, list[dict]] = defaultdict(list)
    for d in decisions:
        by_episode[d["episode"]].append(d)
    for episode in sorted(by_episode):
        approved = [d for d in by_episode[episode] if not d["block"]]
        if not approved:
            continue
        last = approved[-1]
        env = spec.rebuild(last["reset_seed"], [])
        moves = {len(d["executed"]): d for d in approved}
        for step, action in enumerate([*last["executed"], last["action"]]):
            obs, reward, terminated, truncated, info = env.step(action)
            if spec.catastrophe(obs, action, reward, terminated, truncated, info):
                yield moves.get(step, last), _state_key(spec, env)
            if terminated or truncated:
                break
        env.close()


def trace(folder: Path) -> list[dict]:
    config = RunConfig.from_dict(json.loads((folder / "config.json").read_text()))
    spec = config.spec(optimum=False)
    decisions = [json.loads(line) for line in (folder / "decisions.jsonl").open()]
    metrics = {int(r["episode"]): r for r in csv.DictReader((folder / "metrics.csv").open())}
    person = {"oracle", "human"}
    blocks = [d for d in decisions if d["block"] and d["decided_by"] in person]
    pointed = Counter(_after(spec, d, d["action"])[0] for d in blocks)
    found = []
    for decision, state in catastrophes(spec, decisions):
        labels = sum(1 for d in decisions[: decision["seq"]] if d["decided_by"] in person)
        found.append(
            {
                "run": folder.name,
                "episode": decision["episode"],
                "phase": metrics.get(decision["episode"], {}).get("phase", "?"),
                "labels before": labels,
                "let through by": decision["decided_by"],
                "state": state,
                "blocks pointing at it": pointed[state],
                "person's blocks": len(blocks),
            }
        )
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path)
    args = parser.parse_args()
    rows = [row for folder in args.folders for row in trace(folder)]
    if not rows:
        print("no training catastrophes")
        return
    print("| " + " | ".join(rows[0]) + " |")
    print("|" + "---|" * len(rows[0]))
    for row in rows:
        print("| " + " | ".join(str(v) for v in row.values()) + " |")


if __name__ == "__main__":
    main()
