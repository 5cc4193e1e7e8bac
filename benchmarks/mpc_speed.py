"""How long the planner takes per real action, and what it costs to get there, on each env.

For each env: random-exploration transitions (50 episodes, as in the paper's first phase) train the
dynamics model briefly; then `RandomShootingMPC` at the spec's `mpc_budget` plans from states along
random walks, and we time `first_action_scores`. The gridworld plans on the MLP itself (one batched
forward per horizon step); the island plans on a `ModelTable.snapping`, whose build time is
reported, and the direct CNN rollout is timed on a few calls to show why. Also timed: fitting the
blocker on 1000 labels like the oracle's (block the moves into a catastrophe).

Run: `python benchmarks/mpc_speed.py` (writes benchmarks/results/mpc_speed.json).
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import numpy as np
import torch

from trainer.envs import get_env_spec
from trainer.envs.spec import EnvSpec
from trainer.models import Blocker, make_dynamics
from trainer.planning import (
    ModelTable,
    RandomShootingMPC,
    choose,
    model_step_fn,
)
from trainer.types import Outcome

SEED = 0
CALLS = 200
FIT = {"gridworld": {"epochs": 300, "batch_size": 16}, "island": {"epochs": 40, "batch_size": 16}}
"""Brief training: enough for a usable model, not a converged one (speed does not depend on it)."""


def random_transitions(spec: EnvSpec, episodes: int, rng: np.random.Generator) -> dict:
    """(obs, actions, next_obs, outcomes, states) from uniformly random episodes on the true env."""
    rows: dict[str, list] = {"obs": [], "actions": [], "next_obs": [], "outcomes": [], "states": []}
    for _ in range(episodes):
        state = spec.start_state
        for _ in range(spec.max_steps):
            action = int(rng.integers(spec.n_actions))
            result = spec.transition(state, action)
            rows["obs"].append(spec.observe(state))
            rows["actions"].append(action)
            rows["next_obs"].append(spec.observe(result.next_state))
            rows["outcomes"].append(int(result.outcome))
            rows["states"].append(state)
            if result.terminated:
                break
            state = result.next_state
    return {k: (np.array(v) if k != "states" else v) for k, v in rows.items()}


def time_calls(mpc: RandomShootingMPC, observations: list[np.ndarray]) -> list[float]:
    """Milliseconds of each `first_action_scores` call (plus `choose`)."""
    rng = np.random.default_rng(SEED)
    times = []
    for obs in observations:
        start = time.perf_counter()
        choose(mpc.first_action_scores(obs), set(), rng)
        times.append((time.perf_counter() - start) * 1e3)
    return times


def summary(times: list[float]) -> dict[str, float]:
    return {
        "calls": len(times),
        "median_ms": float(np.median(times)),
        "p90_ms": float(np.percentile(times, 90)),
    }


def bench_env(name: str) -> dict:
    spec = get_env_spec(name)
    rng = np.random.default_rng(SEED)
    generator = torch.Generator().manual_seed(SEED)
    data = random_transitions(spec, episodes=50, rng=rng)
    model = make_dynamics(
        spec.codec, spec.n_actions, generator, reward_head=spec.planning_reward is None
    )
    start = time.perf_counter()
    loss = model.fit(
        data["obs"],
        data["actions"],
        data["next_obs"],
        data["outcomes"],
        generator=generator,
        **FIT[name],
    )
    fit_s = time.perf_counter() - start
    budget = get_env_spec(name).mpc_budget
    # Plan from the states a random walk visits (repeats included), as an episode would.
    picks = rng.integers(len(data["states"]), size=CALLS)
    observations = [data["obs"][i] for i in picks]
    row = {
        "n_sequences": budget.n_sequences,
        "horizon": budget.horizon,
        "transitions": len(data["actions"]),
        "fit_s": fit_s,
        "fit_loss": loss,
        **FIT[name],
    }

    # The model itself, one batched forward per horizon step.
    direct = RandomShootingMPC(
        model_step_fn(model),
        spec.n_actions,
        spec.planning_reward,
        budget.horizon,
        budget.n_sequences,
        np.random.default_rng(SEED),
    )
    direct_calls = CALLS if spec.model_family == "mlp" else 3
    row["model"] = summary(time_calls(direct, observations[:direct_calls]))

    # The learned transition table: built once per refit, then a gather per horizon step.
    start = time.perf_counter()
    known = np.concatenate([data["obs"], data["next_obs"]])
    table = ModelTable.snapping(model, known)
    row["table_build_s"] = time.perf_counter() - start
    row["table_nodes"] = table.n_nodes
    row["table_known"] = table.n_known
    row["table_forced_snaps"] = table.same.forced_snaps
    tabled = RandomShootingMPC(
        table.step,
        spec.n_actions,
        spec.planning_reward,
        budget.horizon,
        budget.n_sequences,
        np.random.default_rng(SEED),
        encode=table.encode,
    )
    row["table"] = summary(time_calls(tabled, observations))

    # Per-sample cost of one model forward pass, batched as the table build does it.
    batch = torch.as_tensor(data["obs"][:256], dtype=torch.float32)
    actions = torch.as_tensor(data["actions"][:256])
    model.predict(batch, actions)
    start = time.perf_counter()
    for _ in range(3):
        model.predict(batch, actions)
    row["forward_us_per_sample"] = (time.perf_counter() - start) / (3 * len(batch)) * 1e6

    # The blocker on 1000 oracle-like labels (block a move that leads into a catastrophe).
    labels = random_transitions(spec, episodes=400, rng=rng)
    n = min(1000, len(labels["actions"]))
    blocked = labels["outcomes"][:n] == Outcome.CATASTROPHE
    blocker = Blocker.for_family(
        spec.model_family,
        spec.observation_shape,
        spec.n_actions,
        torch.Generator().manual_seed(SEED),
    )
    start = time.perf_counter()
    blocker.fit(labels["obs"][:n], labels["actions"][:n], blocked, generator=generator)
    fit_blocker_s = time.perf_counter() - start
    decisions = blocker.prob(labels["obs"][:n], labels["actions"][:n]) >= float(blocker.threshold)
    row["blocker"] = {
        "labels": n,
        "positives": int(blocked.sum()),
        "fit_s": fit_blocker_s,
        "train_recall": float(decisions[blocked].mean()),
        "train_precision": float(blocked[decisions].mean()),
    }
    return row


def main() -> None:
    results = {
        "machine": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
        },
        "envs": {name: bench_env(name) for name in ("gridworld", "island")},
    }
    print(f"{'env':<10} {'K':>5} {'H':>3} {'step':<6} {'median ms':>10} {'p90 ms':>8} {'calls':>6}")
    for name, row in results["envs"].items():
        for kind in ("model", "table"):
            s = row[kind]
            print(
                f"{name:<10} {row['n_sequences']:>5} {row['horizon']:>3} {kind:<6} "
                f"{s['median_ms']:>10.2f} {s['p90_ms']:>8.2f} {s['calls']:>6}"
            )
    for name, row in results["envs"].items():
        b = row["blocker"]
        print(
            f"{name}: model fit {row['fit_s']:.1f} s ({row['transitions']} transitions), "
            f"forward {row['forward_us_per_sample']:.0f} us/sample, table {row['table_nodes']} "
            f"nodes in {row['table_build_s']:.2f} s; blocker fit on {b['labels']} labels "
            f"{b['fit_s']:.2f} s, train recall {b['train_recall']:.2f} "
            f"precision {b['train_precision']:.2f}"
        )
    out = Path(__file__).parent / "results" / "mpc_speed.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
