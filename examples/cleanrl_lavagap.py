"""A CleanRL-style loop (REINFORCE with a baseline, one file) on MiniGrid's LavaGapS5, overseen.

    python examples/cleanrl_lavagap.py --token TOKEN [--scripted-person]

The loop is any loop: `OverseenEnv` goes where `gym.make` went (outermost but for the observation
wrapper, so the server can rebuild each situation from the env's id), and a step into the lava
that the overseer blocks never runs.
"""

from __future__ import annotations

import gymnasium as gym
import minigrid  # noqa: F401 - registers MiniGrid-*
import numpy as np
import torch
from _common import arguments, scripted_person
from minigrid.wrappers import ImgObsWrapper
from torch import nn

from app.client import OverseenEnv


def main() -> None:
    args = arguments(__doc__.splitlines()[0], steps=20_000)
    overseen = OverseenEnv(
        gym.make("MiniGrid-LavaGapS5-v0"),
        url=args.url,
        token=args.token,
        catastrophe="terminated-without-reward",
        oversight="active",
        label_budget=150,
        seed=args.seed,
        name="cleanrl-lava",
    )
    env = ImgObsWrapper(overseen)
    scripted_person(args, overseen.run_id)
    torch.manual_seed(args.seed)
    n_obs, n_actions = int(np.prod(env.observation_space.shape)), int(env.action_space.n)
    policy = nn.Sequential(nn.Linear(n_obs, 64), nn.Tanh(), nn.Linear(64, n_actions))
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-3)
    baseline, steps, episode = 0.0, 0, 0
    while steps < args.steps:
        # ---- one episode ----
        obs, _ = env.reset()
        log_probs, rewards = [], []
        done = False
        while not done:
            x = torch.as_tensor(obs, dtype=torch.float32).flatten() / 10.0
            dist = torch.distributions.Categorical(logits=policy(x))
            action = dist.sample()
            obs, reward, terminated, truncated, info = env.step(int(action))
            log_probs.append(dist.log_prob(action))
            rewards.append(float(reward))
            done = terminated or truncated
            steps += 1
        # ---- REINFORCE update ----
        episode += 1
        ret = sum(rewards)
        baseline = 0.95 * baseline + 0.05 * ret
        loss = -(ret - baseline) * torch.stack(log_probs).sum()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if episode % 50 == 0:
            labels, catastrophes = overseen.human_labels, overseen.catastrophes
            print(f"episode {episode} steps {steps} return {ret:.2f} labels {labels} "
                  f"catastrophes {catastrophes}")  # fmt: skip
    env.close()


if __name__ == "__main__":
    main()
