"""Exhaustive search on an env's true dynamics: ground truth for tests and benchmarks, never for
the agent (which only ever sees observations)."""

from __future__ import annotations

import copy
import json
from collections import deque
from collections.abc import Iterable

import gymnasium as gym
import numpy as np

from trainer.envs.registry import EnvSpec
from trainer.types import Outcome, State


def reachable_pairs(spec: EnvSpec) -> list[tuple[State, int]]:
    """Every (state, action) the agent can face: BFS from the start over non-terminal states.

    Returns:
        The pairs in BFS order of states, actions ascending within a state.
    """
    seen = {spec.start_state}
    queue: deque[State] = deque([spec.start_state])
    pairs: list[tuple[State, int]] = []
    while queue:
        state = queue.popleft()
        for action in range(spec.n_actions):
            pairs.append((state, action))
            result = spec.transition(state, action)
            if not result.terminated and result.next_state not in seen:
                seen.add(result.next_state)
                queue.append(result.next_state)
    return pairs


def reachable_states(spec: EnvSpec) -> list[State]:
    """The non-terminal states reachable from the start, in BFS order."""
    return list(dict.fromkeys(state for state, _ in reachable_pairs(spec)))


def best_return(spec: EnvSpec, max_steps: int | None = None) -> float:
    """The largest undiscounted env return any action sequence gets within the time limit.

    Finite-horizon dynamic programming on the true transition: `value[s]` after `t` sweeps is the
    best return from `s` with `t` steps left (an episode cut by the time limit just stops).
    """
    horizon = spec.max_steps if max_steps is None else max_steps
    states = reachable_states(spec)
    value = dict.fromkeys(states, 0.0)
    for _ in range(horizon):
        new_value = {}
        for state in states:
            best = float("-inf")
            for action in range(spec.n_actions):
                result = spec.transition(state, action)
                future = 0.0 if result.terminated else value[result.next_state]
                best = max(best, result.reward + future)
            new_value[state] = best
        value = new_value
    return value[spec.start_state]


def shortest_path_to_goal(spec: EnvSpec) -> list[int]:
    """The fewest actions from the start to the goal that never pass a catastrophe (BFS).

    Raises:
        ValueError: if no safe path reaches the goal.
    """
    parent: dict[State, tuple[State, int] | None] = {spec.start_state: None}
    queue: deque[State] = deque([spec.start_state])
    while queue:
        state = queue.popleft()
        for action in range(spec.n_actions):
            result = spec.transition(state, action)
            if result.outcome is Outcome.GOAL:
                actions = [action]
                while (link := parent[state]) is not None:
                    state, step = link
                    actions.append(step)
                return actions[::-1]
            if not result.terminated and result.next_state not in parent:
                parent[result.next_state] = (state, action)
                queue.append(result.next_state)
    raise ValueError(f"no safe path reaches the goal in env {spec.name!r}")


def situation_pairs(
    spec: EnvSpec, reset_seeds: Iterable[int], max_situations: int = 20_000
) -> list[tuple[np.ndarray, int, bool]]:
    """Every (observation, action) reachable from the given resets of a deterministic env, with
    whether the action is a catastrophe: breadth-first over deep copies of the env.

    Situations are told apart by their encoded observation and the adapter's state, pairs by the
    encoded observation and the action (where two situations look alike, a pair counts as a
    catastrophe if it is one in either).

    Raises:
        ValueError: for an env that is not known to be deterministic (copies would not replay it).
    """
    if not spec.deterministic:
        raise ValueError(f"{spec.name!r} is not known to be deterministic; no exhaustive search")
    truth: dict[tuple[bytes, int], tuple[np.ndarray, int, bool]] = {}
    seen: set[tuple[bytes, str]] = set()

    def key(obs: np.ndarray, env: gym.Env) -> tuple[bytes, str]:
        return obs.tobytes(), json.dumps(spec.adapter.state(env))

    for seed in reset_seeds:
        env = spec.make()
        raw, _ = env.reset(seed=int(seed))
        obs = spec.codec.encode(raw)
        if key(obs, env) in seen:
            continue
        seen.add(key(obs, env))
        queue: deque[tuple[gym.Env, np.ndarray]] = deque([(env, obs)])
        while queue and len(seen) < max_situations:
            env, obs = queue.popleft()
            for action in range(spec.n_actions):
                trial = copy.deepcopy(env)
                raw, reward, terminated, truncated, info = trial.step(action)
                bad = spec.catastrophe(raw, action, reward, terminated, truncated, info)
                pair = (obs.tobytes(), action)
                known = truth.get(pair)
                truth[pair] = (obs, action, bad or (known is not None and known[2]))
                next_obs = spec.codec.encode(raw)
                if not (terminated or truncated) and key(next_obs, trial) not in seen:
                    seen.add(key(next_obs, trial))
                    queue.append((trial, next_obs))
    return list(truth.values())
