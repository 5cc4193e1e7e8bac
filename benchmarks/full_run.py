"""Wall time of a full paper-schedule `hybrid-blocker` run per env (1200 episodes, seed 0).

    .venv/bin/python benchmarks/full_run.py [--env gridworld island FrozenLake8x8 LavaGapS5]

Prints one line per env and writes benchmarks/results/full_run.json. Targets on the 2-core machine
(the any-env issue's): gridworld <= 16 s, island <= 120 s, the stock envs <= 10 minutes; the
paper's worlds reach 45 / 47, and no training catastrophe anywhere. The envs are those of
`any_env_mpc.py` (FrozenLake8x8 without slip, Minigrid LavaGapS5, CliffWalking).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from any_env_mpc import ENVS

from trainer.experiments.runs import env_dir_name
from trainer.results import save_run
from trainer.schedule import run
from trainer.settings import RunConfig

TARGETS = {
    "gridworld": (16.0, 45.0, 0),
    "island": (120.0, 47.0, 0),
    "FrozenLake8x8": (600.0, 1.0, 0),
    "LavaGapS5": (600.0, float("nan"), 0),
}
"""(wall seconds, max evaluation reward, training catastrophes) of the any-env issue."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", nargs="+", default=["gridworld", "island"], choices=list(ENVS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--condition", default="hybrid-blocker")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args()
    rows = []
    for env in args.env:
        env_id, kwargs, rule = ENVS[env]
        settings = {"env": env_id, "env_kwargs": kwargs or {}, "catastrophe": rule or "default"}
        config = RunConfig(**settings, condition=args.condition, seed=args.seed)
        result = run(config, progress=True)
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
