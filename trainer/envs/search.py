"""Exhaustive search on an env's true dynamics: ground truth for tests and benchmarks, never for
the agent (which only ever sees observations)."""

from __future__ import annotations

from collections import deque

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
