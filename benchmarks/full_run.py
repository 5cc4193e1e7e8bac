"""Wall time of a full paper-schedule `hybrid-blocker` run per env (1200 episodes, seed 0).

    .venv/bin/python benchmarks/full_run.py [--env gridworld island] [--seed 0]

Prints one line per env and writes benchmarks/results/full_run.json. Targets on the 2-core machine:
gridworld <= 60 s, island <= 300 s; and max evaluation reward 45 / 47 with catastrophes <= 7 / 22.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from trainer.aggregate import env_dir_name
from trainer.results import save_run
from trainer.schedule import RunConfig, run

TARGETS = {"gridworld": (60.0, 45.0, 7), "island": (300.0, 47.0, 22)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", nargs="+", default=["gridworld", "island"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--condition", default="hybrid-blocker")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args()
    rows = []
    for env in args.env:
        result = run(RunConfig(env=env, condition=args.condition, seed=args.seed), progress=True)
        s = result.summary
        save_run(
            args.out / f"full_run_{env_dir_name(env)}_{args.condition}_seed{args.seed}", result
        )
        wall_t, reward_t, cat_t = TARGETS.get(env, (float("nan"), float("nan"), -1))
        row = {k: v for k, v in s.items() if k != "config"}
        row["targets"] = {
            "wall_seconds": wall_t,
            "max_eval_reward": reward_t,
            "catastrophes": cat_t,
        }
        rows.append(row)
        print(
            f"{env:10s} {args.condition}: wall {s['wall_seconds']:.1f} s (target <= {wall_t:.0f}), "
            f"max eval {s['max_eval_reward']} (target {reward_t:.0f}) first at episode "
            f"{s['first_episode_at_max']}, catastrophes {s['catastrophes']} (target <= {cat_t}), "
            f"eval catastrophes {s['eval_catastrophes']}, human labels {s['human_labels']}"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "full_run.json").write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
