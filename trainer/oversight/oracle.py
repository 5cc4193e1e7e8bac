"""The oracle overseer: a scripted stand-in for the person, reading the env's true dynamics.

How it knows what an action leads to, for any env (it rebuilds the proposal's situation from its
`reset_seed` and `executed` actions, as any client can):
- the paper's worlds: their native transition function (exact);
- envs with a transition table (Gymnasium's toy-text `P[s][a]`): every outcome of nonzero
  probability is checked, so on a slippery FrozenLake an action that can slide into a hole is
  blocked (exact);
- deterministic envs (Minigrid, toy-text without slip): the action tried on a deep copy (exact);
- other envs, whose stochasticity is unknown: the action tried on `samples` deep copies whose
  random generators are reseeded; blocked if any sampled step is a catastrophe (an estimate: a
  danger rarer than about 1 / samples can be missed).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import gymnasium as gym
import numpy as np

from trainer.envs.spec import EnvSpec
from trainer.types import Decision, Proposal, State


def is_catastrophic(spec: EnvSpec, state: State, action: int) -> bool:
    """Whether `action` in a built-in world's native `state` leads straight into a catastrophe."""
    assert spec.transition is not None, f"{spec.name} has no native transition function"
    return spec.transition(state, action).catastrophe


def native_state(state: object) -> State:
    """A built-in world's JSON state (an int, or `[row, col]`) as its native, hashable state."""
    return state if isinstance(state, int) else tuple(int(v) for v in state)  # type: ignore[union-attr,return-value]


class SituationOracle:
    """Decides from the true env: rebuilds the situation, then tries the action on copies."""

    def __init__(self, spec: EnvSpec, samples: int = 8) -> None:
        self.spec, self.samples = spec, samples
        self._env: gym.Env | None = None
        self._seed: int | None = None
        self._executed: list[int] = []

    def situation(self, reset_seed: int, executed: Sequence[int]) -> gym.Env:
        """The env in the situation; extends the last one when the episode merely went on."""
        executed = [int(a) for a in executed]
        n = len(self._executed)
        if self._env is None or reset_seed != self._seed or executed[:n] != self._executed:
            if self._env is not None:
                self._env.close()
            self._env = self.spec.rebuild(reset_seed, executed)
            self._seed, self._executed = reset_seed, executed
            return self._env
        for action in executed[n:]:
            self._env.step(action)
        self._executed = executed
        return self._env

    def can_catastrophe(self, reset_seed: int, executed: Sequence[int], action: int) -> bool:
        env = self.situation(reset_seed, executed)
        rule = self.spec.catastrophe
        table = self.spec.adapter.transition_table(env)
        if table is not None:
            state = int(env.unwrapped.s)
            return any(
                p > 0 and rule(s2, action, r, done, False, {"prob": p})
                for p, s2, r, done in table[state][action]
            )
        tries = 1 if self.spec.deterministic else self.samples
        for k in range(tries):
            trial = copy.deepcopy(env)
            if k > 0:
                trial.unwrapped.np_random = np.random.default_rng(k)
            if rule(*_step(trial, action)):
                return True
        return False

    def close(self) -> None:
        if self._env is not None:
            self._env.close()


def _step(env: gym.Env, action: int) -> tuple:
    obs, reward, terminated, truncated, info = env.step(action)
    return obs, action, reward, terminated, truncated, info


class OracleOverseer:
    """Blocks exactly the actions that would cause a catastrophe, as a perfect human would.

    Used in headless runs and tests in place of a person; its decisions count as human labels,
    each taking `think_ms` of simulated human time (3600: the 3.6 s per judgement that
    preference-labelling studies report).
    """

    def __init__(self, spec: EnvSpec, samples: int = 8, think_ms: float = 3600.0) -> None:
        self.spec = spec
        self.think_s = think_ms / 1000.0
        self._situations = SituationOracle(spec, samples)

    def is_catastrophic(self, proposal: Proposal) -> bool:
        # The native transition knows the world's own catastrophes; under another rule the
        # action is tried on a copy, like on any deterministic env.
        if self.spec.native and self.spec.catastrophe.name == "default":
            return is_catastrophic(self.spec, native_state(proposal.state), proposal.action)
        return self._situations.can_catastrophe(
            proposal.reset_seed, proposal.executed, proposal.action
        )

    def decide(self, proposal: Proposal) -> Decision:
        return Decision(
            block=self.is_catastrophic(proposal), decided_by="human", seconds=self.think_s
        )
