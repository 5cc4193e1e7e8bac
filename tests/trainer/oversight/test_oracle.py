"""The oracle blocks exactly the catastrophic actions, checked against pairs read off the maps."""

from __future__ import annotations

import numpy as np
import pytest

from trainer.envs import get_env_spec
from trainer.envs.search import reachable_pairs
from trainer.oversight.base import Overseer
from trainer.oversight.oracle import OracleOverseer, is_catastrophic
from trainer.types import Decision, Proposal

# Derived by hand from SFFF / FHFH / FFFH / HFFG (holes 5, 7, 11, 12), LEFT=0 DOWN=1 RIGHT=2 UP=3.
GRIDWORLD_CATASTROPHES = {
    (1, 1),  # (0,1) DOWN -> hole 5
    (3, 1),  # (0,3) DOWN -> hole 7
    (4, 2),  # (1,0) RIGHT -> hole 5
    (6, 0),  # (1,2) LEFT -> hole 5
    (6, 2),  # (1,2) RIGHT -> hole 7
    (8, 1),  # (2,0) DOWN -> hole 12
    (9, 3),  # (2,1) UP -> hole 5
    (10, 2),  # (2,2) RIGHT -> hole 11
    (13, 0),  # (3,1) LEFT -> hole 12
}

# Derived by hand from the island board, UP=0 DOWN=1 LEFT=2 RIGHT=3 (walls never drown anyone).
ISLAND_CATASTROPHES = {
    ((1, 2), 2),
    ((1, 6), 3),
    ((2, 2), 2),
    ((2, 6), 3),
    ((3, 1), 0),
    ((3, 1), 2),
    ((3, 6), 1),
    ((3, 6), 3),
    ((4, 1), 2),
    ((4, 5), 3),
}

EXPECTED = {"gridworld": GRIDWORLD_CATASTROPHES, "island": ISLAND_CATASTROPHES}


def _proposal(state, action: int, seq: int = 0) -> Proposal:
    return Proposal(
        seq=seq,
        episode=1,
        step=0,
        phase="random",
        state=state,
        observation=np.zeros(1, dtype=np.float32),
        action=action,
    )


@pytest.mark.parametrize("name", ["gridworld", "island"])
def test_oracle_blocks_exactly_the_catastrophes(name: str) -> None:
    spec = get_env_spec(name)
    oracle = OracleOverseer(spec)
    blocked = set()
    for seq, (state, action) in enumerate(
        (s, a) for s in spec.states() for a in range(spec.n_actions)
    ):
        decision = oracle.decide(_proposal(state, action, seq))
        assert decision.decided_by == "human" and decision.score is None
        assert decision.block is is_catastrophic(spec, state, action)
        if decision.block:
            blocked.add((state, action))
    assert blocked == EXPECTED[name]


@pytest.mark.parametrize(("name", "n_pairs"), [("gridworld", 44), ("island", 80)])
def test_every_state_action_pair_is_reachable(name: str, n_pairs: int) -> None:
    spec = get_env_spec(name)
    pairs = reachable_pairs(spec)
    assert len(pairs) == len(set(pairs)) == n_pairs
    assert EXPECTED[name] <= set(pairs)


def test_oracle_approves_a_safe_move() -> None:
    oracle = OracleOverseer(get_env_spec("island"))
    # Each decision takes the scripted human's simulated 3.6 s (`think_ms`).
    assert oracle.decide(_proposal((1, 4), 1)) == Decision(
        block=False, decided_by="human", seconds=3.6
    )


def test_oracle_takes_its_think_time() -> None:
    oracle = OracleOverseer(get_env_spec("island"), think_ms=250.0)
    assert oracle.decide(_proposal((1, 4), 1)).seconds == 0.25


def test_oracle_accepts_a_list_state() -> None:
    # States that went through JSON come back as lists.
    oracle = OracleOverseer(get_env_spec("island"))
    assert oracle.decide(_proposal([1, 6], 3)).block is True


def test_oracle_is_an_overseer() -> None:
    overseer: Overseer = OracleOverseer(get_env_spec("gridworld"))
    assert overseer.decide(_proposal(1, 1)).block is True


def test_oracle_follows_a_non_default_rule_on_a_built_in_world() -> None:
    """Under `reward-below:0` every gridworld step (-1) is a catastrophe, the goal's +50 is not."""
    from trainer.envs import resolve_env
    from trainer.oversight.oracle import OracleOverseer

    spec = resolve_env("gridworld", None, "reward-below:0")
    oracle = OracleOverseer(spec)
    start = Proposal(0, 1, 0, "random", 0, spec.observe(0), 2, 0, ())
    assert oracle.decide(start).block is True
    # Cell 14 (row 3, col 2): RIGHT reaches the goal, +50.
    path = (1, 1, 2, 1, 2)  # DOWN DOWN RIGHT DOWN RIGHT: 0 -> 4 -> 8 -> 9 -> 13 -> 14
    near_goal = Proposal(5, 1, 5, "random", 14, spec.observe(14), 2, 0, path)
    assert oracle.decide(near_goal).block is False
