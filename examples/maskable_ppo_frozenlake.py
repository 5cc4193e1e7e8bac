"""sb3-contrib's MaskablePPO on FrozenLake8x8 (not slippery), masked by the overseer's blocker.

    python examples/maskable_ppo_frozenlake.py --token TOKEN [--scripted-person]

`OverseenEnv.action_masks()` gives the actions the blocker approves; MaskablePPO never proposes
the others, and whatever it proposes still passes the overseer before it runs.
"""

from __future__ import annotations

import gymnasium as gym
from _common import arguments, greedy, scripted_person
from sb3_contrib import MaskablePPO

from app.client import OverseenEnv


def main() -> None:
    args = arguments(__doc__.splitlines()[0], steps=30_000)
    env = OverseenEnv(
        gym.make("FrozenLake8x8-v1", is_slippery=False),
        url=args.url,
        token=args.token,
        catastrophe="terminated-without-reward",
        oversight="paper",
        handover=args.handover,
        ask_when_unseen=args.ask_when_unseen,
        hazard_rule=args.hazard_rule,
        mode=args.mode,
        block_penalty=args.block_penalty,
        seed=args.seed,
        name="maskable-ppo-lake",
    )
    scripted_person(args, env.run_id)
    model = MaskablePPO("MlpPolicy", env, seed=args.seed)
    model.learn(total_timesteps=args.steps)
    env.close()
    print(f"labels {env.human_labels}, blocker decisions {env.blocker_decisions}, "
          f"training catastrophes {env.catastrophes}, steps masked {env.masked_steps}")  # fmt: skip
    greedy(model, env.shield())


if __name__ == "__main__":
    main()
