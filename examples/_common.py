"""What the examples share: their command line, and the scripted person for a demo."""

from __future__ import annotations

import argparse
import os
import threading
from typing import Any

import gymnasium as gym

from trainer.settings import SWITCH


def arguments(description: str, steps: int, gamma: bool = False) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=description)
    if gamma:
        parser.add_argument(
            "--gamma",
            type=float,
            default=0.9,
            help="the agent's discount. With a reward only at the goal, a loop is worth nearly as "
            "much as the way there at SB3's 0.99, and the greedy policy looped; at 0.9 it reached "
            'the goal (RESULTS.md, "Any agent": 4x4 seeds 0-2, and 8x8 in process)',
        )
    parser.add_argument("--url", default="http://127.0.0.1:8000", help="the Overseer server")
    parser.add_argument("--token", default=os.environ.get("OVERSEER_TOKEN"), help="an admin token")
    parser.add_argument("--steps", type=int, default=steps, help="agent steps to train")
    parser.add_argument("--seed", type=int, default=0, help="the agent's and the run's seed")
    parser.add_argument("--handover", type=int, default=300, help="the person's labels")
    parser.add_argument(
        "--ask-when-unseen",
        type=int,
        default=0,
        help="after the handover, ask the person about pairs their labels never showed, at most "
        "this many times (0: the paper, the blocker alone)",
    )
    parser.add_argument(
        "--hazard-rule",
        choices=SWITCH,
        default="auto",
        help="a move predicted to lead where a move the person blocked leads, or where a "
        "catastrophe happened, is blocked unasked (auto: with active oversight; "
        "app.client.oversight)",
    )
    parser.add_argument(
        "--stay-known",
        choices=SWITCH,
        default="auto",
        help="paper oversight: once the blocker decides, a move predicted to lead to a state the "
        "agent never stood in safely is blocked (on; auto: off under paper oversight)",
    )
    parser.add_argument(
        "--mode",
        choices=("replace", "penalty"),
        default="replace",
        help="a blocked action: replaced by the safest approved one (the agent gets its reward "
        "less BLOCK_PENALTY), or nothing runs and the agent gets -BLOCK_PENALTY; either way it "
        "learns the blocked move is worse, so its greedy policy avoids it without the overseer",
    )
    parser.add_argument(
        "--block-penalty", type=float, default=0.1, help="what a blocked move costs the agent"
    )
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


def greedy(model: Any, shield: Any) -> None:
    """A trained SB3 model's deterministic policy on FrozenLake8x8 from the start: alone (no
    overseer, no mask), then deployed under the wrapper with the run's shield (the blocker
    fitted in training and every verdict of the person's) deciding locally. Does it reach the
    goal, and in how many steps?"""
    from app.client import OverseenEnv

    def lake() -> gym.Env:
        return gym.make("FrozenLake8x8-v1", is_slippery=False)

    print(f"greedy policy alone: {_episode(model, lake())}")
    shielded = OverseenEnv(lake(), overseer=shield, catastrophe="terminated-without-reward")
    print(f"greedy policy under the shield: {_episode(model, shielded)}")


def _episode(model: Any, env: gym.Env) -> str:
    obs, _ = env.reset(seed=0)
    replaced = 0
    for step in range(1, 201):
        action = int(model.predict(obs, deterministic=True)[0])
        obs, reward, terminated, truncated, info = env.step(action)
        replaced += bool(info.get("is_intervention"))
        if terminated or truncated:
            end = "the goal" if reward > 0 else "a hole" if terminated else "the time limit"
            return f"{end} after {step} steps ({replaced} of its moves replaced)"
    return f"no end in 200 steps ({replaced} of its moves replaced)"
