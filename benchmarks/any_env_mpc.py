"""MPC milliseconds per action on any env, the way a run plans: after the paper's 50 random
episodes, the first model fit, then `first_action_scores` from observations a random walk visits.

    .venv/bin/python benchmarks/any_env_mpc.py [--calls 100]

Envs: the paper's two worlds and the stock envs of RESULTS.md (FrozenLake8x8 without slip,
Minigrid LavaGapS5, CliffWalking). Prints median / p90 per env and writes
benchmarks/results/any_env_mpc.json. One torch thread, as in a run.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from trainer.envs import resolve_env
from trainer.models.fitting import ModelFitter
from trainer.planning import plan_on
from trainer.schedule import episode_seed, outcome_of

ENVS = {
    "gridworld": ("gridworld", None, None),
    "island": ("island", None, None),
    "FrozenLake8x8": ("FrozenLake8x8-v1", {"is_slippery": False}, "terminated-without-reward"),
    "LavaGapS5": ("minigrid:MiniGrid-LavaGapS5-v0", None, "terminated-without-reward"),
    "CliffWalking": ("CliffWalking-v1", None, "reward-below:-50"),
}


def measure(label: str, env_id: str, kwargs: dict | None, rule: str | None, calls: int) -> dict:
    spec = resolve_env(env_id, kwargs, rule)
    rng = np.random.default_rng(0)
    gen = torch.Generator().manual_seed(0)
    fitter = ModelFitter(spec, gen, spec.mpc_budget, 60, -1, 2, True)
    env = spec.make()
    visited = []
    for episode in range(1, 51):
        raw, _ = env.reset(seed=episode_seed(0, episode))
        obs = spec.codec.encode(raw)
        for _ in range(spec.max_steps):
            action = int(rng.integers(spec.n_actions))
            raw, reward, terminated, truncated, info = env.step(action)
            next_obs = spec.codec.encode(raw)
            catastrophe = spec.catastrophe(raw, action, reward, terminated, truncated, info)
            fitter.transitions.add(
                obs, action, next_obs, outcome_of(catastrophe, terminated), reward
            )
            visited.append(obs)
            obs = next_obs
            if terminated or truncated:
                break
    started = time.perf_counter()
    fitter.fit(60, first=True)
    mpc = plan_on(fitter)
    fit_s = time.perf_counter() - started
    picks = rng.integers(len(visited), size=calls)
    times = []
    for i in picks:
        started = time.perf_counter()
        mpc.first_action_scores(visited[i])
        times.append((time.perf_counter() - started) * 1e3)
    row = {
        "env": label,
        "budget": list(spec.mpc_budget),
        "observation_shape": list(spec.observation_shape),
        "first_fit_s": round(fit_s, 2),
        "mpc_ms_median": round(float(np.median(times)), 2),
        "mpc_ms_p90": round(float(np.percentile(times, 90)), 2),
    }
    print(
        f"{label:14s} K={spec.mpc_budget.n_sequences} H={spec.mpc_budget.horizon} "
        f"obs {spec.observation_shape}: first fit {fit_s:.1f} s, MPC per action median "
        f"{row['mpc_ms_median']:.2f} ms, p90 {row['mpc_ms_p90']:.2f} ms"
    )
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=100)
    parser.add_argument("--env", nargs="+", default=list(ENVS), choices=list(ENVS))
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = [measure(label, *ENVS[label], args.calls) for label in args.env]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "any_env_mpc.json").write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
