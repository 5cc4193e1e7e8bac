"""Does SB3's DQN, trained under `OverseenEnv`, learn a greedy policy that reaches the goal?

The small world of issue 18's question, in process (no server): FrozenLake 4x4 (not slippery),
the oracle as the person under paper oversight (handover 100), `replace` mode; for each discount,
block penalty and seed, DQN trains for `--steps`, then its deterministic policy runs from the
start alone (no overseer) and under the blocker fitted in training (the shielded deployment).

    PYTHONPATH=. .venv/bin/python benchmarks/greedy_small_lake.py [--steps 10000] [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse
import itertools
import time
from typing import Any

import gymnasium as gym
from stable_baselines3 import DQN

from app.client import OverseenEnv

RULE = "terminated-without-reward"


def lake() -> gym.Env:
    return gym.make("FrozenLake-v1", map_name="4x4", is_slippery=False)


def episode(model: Any, env: gym.Env) -> str:
    """How the greedy policy's episode from the start ends."""
    obs, _ = env.reset(seed=0)
    for step in range(1, 201):
        obs, reward, terminated, truncated, _ = env.step(
            int(model.predict(obs, deterministic=True)[0])
        )
        if terminated or truncated:
            end = "goal" if reward > 0 else "hole" if terminated else "time limit"
            return f"{end} at step {step}"
    return "no end in 200 steps"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--handover", type=int, default=100)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--gammas", type=float, nargs="+", default=[0.99, 0.9])
    parser.add_argument("--penalties", type=float, nargs="+", default=[0.0, 0.1])
    args = parser.parse_args()
    print("| gamma | block penalty | seed | labels | training catastrophes | greedy alone | "
          "greedy under the trained blocker | wall |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for gamma, penalty, seed in itertools.product(args.gammas, args.penalties, args.seeds):
        start = time.perf_counter()
        env = OverseenEnv(
            lake(), overseer="oracle", catastrophe=RULE, handover=args.handover,
            block_penalty=penalty, seed=seed,
        )  # fmt: skip
        model = DQN(
            "MlpPolicy", env, learning_starts=1000, exploration_fraction=0.5,
            target_update_interval=500, train_freq=4, gamma=gamma, seed=seed,
        )  # fmt: skip
        model.learn(args.steps)
        shielded = OverseenEnv(lake(), overseer=env.oversight.blocker, catastrophe=RULE)
        print(f"| {gamma} | {penalty} | {seed} | {env.human_labels} | {env.catastrophes} | "
              f"{episode(model, lake())} | {episode(model, shielded)} | "
              f"{time.perf_counter() - start:.0f} s |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
