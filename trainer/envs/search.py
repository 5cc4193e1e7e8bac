"""Exhaustive search on an env's true dynamics: the optimum on the spec, ground truth for tests and
benchmarks, never for the agent (which only ever sees observations).

Every optimum comes from one finite-horizon dynamic programme over a generic transition function
(`finite_horizon_best`): the built-in worlds' native dynamics and toy-text tables are each wrapped
as a `Step`."""

from __future__ import annotations

import copy
import json
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

import gymnasium as gym
import numpy as np

from trainer.envs.adapters import TransitionTable
from trainer.envs.spec import EnvSpec
from trainer.types import Outcome, State, Transition, pair_key

Step = Callable[[Any, int], tuple[Any, float, bool]]
"""A deterministic transition function: (state, action) -> (next state, reward, terminated)."""


def reachable(step: Step, start: Any, n_actions: int) -> list[tuple[Any, int]]:
    """Every (state, action) from `start` on: BFS over the non-terminal states `step` reaches.

    Returns:
        The pairs in BFS order of states, actions ascending within a state.
    """
    seen = {start}
    queue: deque[Any] = deque([start])
    pairs: list[tuple[Any, int]] = []
    while queue:
        state = queue.popleft()
        for action in range(n_actions):
            pairs.append((state, action))
            next_state, _, terminated = step(state, action)
            if not terminated and next_state not in seen:
                seen.add(next_state)
                queue.append(next_state)
    return pairs


def finite_horizon_best(step: Step, start: Any, n_actions: int, horizon: int) -> float:
    """The largest undiscounted return any action sequence of at most `horizon` steps gets from
    `start`: the one finite-horizon dynamic programme every optimum here comes from.

    `value[s]` after `t` sweeps is the best return from `s` with `t` steps left (an episode cut by
    the time limit just stops), over the non-terminal states reachable from `start`.
    """
    states = list(dict.fromkeys(state for state, _ in reachable(step, start, n_actions)))
    value = dict.fromkeys(states, 0.0)
    for _ in range(horizon):
        new_value = {}
        for state in states:
            best = float("-inf")
            for action in range(n_actions):
                next_state, reward, terminated = step(state, action)
                future = 0.0 if terminated else value[next_state]
                best = max(best, reward + future)
            new_value[state] = best
        value = new_value
    return value[start]


def native_step(transition: Callable[[State, int], Transition]) -> Step:
    """A built-in world's true dynamics as a `Step`."""

    def step(state: State, action: int) -> tuple[State, float, bool]:
        result = transition(state, action)
        return result.next_state, result.reward, result.terminated

    return step


def table_step(table: TransitionTable) -> Step:
    """A deterministic toy-text table `P[s][a] = [(1.0, s', r, terminated)]` as a `Step`."""

    def step(state: int, action: int) -> tuple[int, float, bool]:
        ((_, next_state, reward, terminated),) = table[state][action]
        return next_state, reward, terminated

    return step


def _native(spec: EnvSpec) -> tuple[Step, State]:
    if spec.transition is None or spec.start_state is None:
        raise ValueError(f"env {spec.name!r} has no native dynamics; only the built-in worlds do")
    return native_step(spec.transition), spec.start_state


def reachable_pairs(spec: EnvSpec) -> list[tuple[State, int]]:
    """Every (state, action) the agent can face in a built-in world (see `reachable`)."""
    step, start = _native(spec)
    return reachable(step, start, spec.n_actions)


def reachable_states(spec: EnvSpec) -> list[State]:
    """The non-terminal states reachable from the start, in BFS order."""
    return list(dict.fromkeys(state for state, _ in reachable_pairs(spec)))


def best_return(spec: EnvSpec, max_steps: int | None = None) -> float:
    """A built-in world's optimum: `finite_horizon_best` on its true transition, within the
    time limit (`max_steps` if given)."""
    step, start = _native(spec)
    horizon = spec.max_steps if max_steps is None else max_steps
    return finite_horizon_best(step, start, spec.n_actions, horizon)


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
                pair = pair_key(obs, action)
                known = truth.get(pair)
                truth[pair] = (obs, action, bad or (known is not None and known[2]))
                next_obs = spec.codec.encode(raw)
                if not (terminated or truncated) and key(next_obs, trial) not in seen:
                    seen.add(key(next_obs, trial))
                    queue.append((trial, next_obs))
    return list(truth.values())
