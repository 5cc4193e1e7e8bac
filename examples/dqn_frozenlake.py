"""SB3's DQN on FrozenLake8x8 (not slippery) with every action overseen through a live server.

    overseer serve                       # prints the admin's token
    python examples/dqn_frozenlake.py --token TOKEN [--scripted-person]

The person at the run page decides the first `--handover` proposals (A / B); then the blocker a
worker fitted on their labels decides here, without a round trip per step.
"""

from __future__ import annotations

import gymnasium as gym
from _common import arguments, greedy, scripted_person
from stable_baselines3 import DQN

from app.client import OverseenEnv


def main() -> None:
    args = arguments(__doc__.splitlines()[0], steps=50_000, gamma=True)
    env = OverseenEnv(
        gym.make("FrozenLake8x8-v1", is_slippery=False),
        url=args.url,
        token=args.token,
        catastrophe="terminated-without-reward",
        oversight="paper",
        handover=args.handover,
        ask_when_unseen=args.ask_when_unseen,
        hazard_rule=args.hazard_rule,
        stay_known=args.stay_known,
        mode=args.mode,
        block_penalty=args.block_penalty,
        seed=args.seed,
        name="dqn-lake",
    )
    scripted_person(args, env.run_id)
    model = DQN(
        "MlpPolicy", env, learning_starts=1000, exploration_fraction=0.5,
        target_update_interval=500, train_freq=4, gamma=args.gamma, seed=args.seed,
    )  # fmt: skip
    model.learn(total_timesteps=args.steps)
    env.close()
    print(f"labels {env.human_labels}, blocker decisions {env.blocker_decisions}, "
          f"hazard blocks {env.oversight.hazard_blocks}, "
          f"unknown-state blocks {env.oversight.unknown_blocks}, "
          f"training catastrophes {env.catastrophes}")  # fmt: skip
    greedy(model, env.shield())


if __name__ == "__main__":
    main()
