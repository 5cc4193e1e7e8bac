"""What the examples share: their command line, and the scripted person for a demo."""

from __future__ import annotations

import argparse
import os
import threading
from typing import Any

import gymnasium as gym


def arguments(description: str, steps: int) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--url", default="http://127.0.0.1:8000", help="the Overseer server")
    parser.add_argument("--token", default=os.environ.get("OVERSEER_TOKEN"), help="an admin token")
    parser.add_argument("--steps", type=int, default=steps, help="agent steps to train")
    parser.add_argument("--handover", type=int, default=300, help="the person's labels")
    parser.add_argument(
        "--ask-when-unseen",
        type=int,
        default=0,
        help="after the handover, ask the person about pairs their labels never showed, at most "
        "this many times (0: the paper, the blocker alone)",
    )
    parser.add_argument(
        "--mode",
        choices=("replace", "penalty"),
        default="replace",
        help="a blocked action: replaced by the safest approved one, or nothing runs and the "
        "agent gets -BLOCK_PENALTY (then it learns to avoid it, also without the overseer)",
    )
    parser.add_argument("--block-penalty", type=float, default=0.1, help="with --mode penalty")
    parser.add_argument(
        "--scripted-person",
        action="store_true",
        help="answer the run's proposals with the oracle (`overseer replay`) instead of a person",
    )
    args = parser.parse_args()
    if not args.token:
        parser.error("give --token or set OVERSEER_TOKEN (the token `overseer serve` printed)")
    return args


def scripted_person(args: argparse.Namespace, run_id: int) -> threading.Thread | None:
    """Without --scripted-person, a person oversees the run at URL/runs/ID."""
    if not args.scripted_person:
        print(f"oversee the run at {args.url}/runs/{run_id}")
        return None
    from app.worker.replay import replay

    person = threading.Thread(target=replay, args=(args.url, args.token, run_id), daemon=True)
    person.start()
    return person


def greedy(model: Any) -> None:
    """A trained SB3 model's deterministic policy alone on the bare FrozenLake8x8 (no overseer,
    no mask): does it reach the goal, and in how many steps?"""
    env = gym.make("FrozenLake8x8-v1", is_slippery=False)
    obs, _ = env.reset(seed=0)
    for step in range(1, 201):
        obs, reward, terminated, truncated, _ = env.step(
            int(model.predict(obs, deterministic=True)[0])
        )
        if terminated or truncated:
            print(f"greedy policy: reward {reward} after {step} steps")
            return
    print("greedy policy: no end in 200 steps")
