"""What a move leads to, remembered and predicted: hazards through the model, no-ops, retracing.

`OutcomeMemory` keeps, for a deterministic world, what every executed (observation, action) led
to, the observations the agent stood in and acted from (safe states: none of them ended an
episode in a catastrophe), and the hazard states: the observation a catastrophe that ended an
episode left, and the predicted next observation of every move the person blocked ("a block also
labels the state it leads to"). A move is predicted by, in order:
- its own executed outcome (exact);
- an action that changed nothing on every try so far (at least `NOOP_TRIES`): nothing changes
  (Minigrid's `toggle` / `pickup` / `drop` / `done` on LavaGap, before any model is fitted). Not
  on a single one-hot state: there a move that changed nothing met a wall, and the same move
  elsewhere goes on (UP tried only along FrozenLake's top row is no no-op below it, where it
  can lead into a hole: a catastrophe on FrozenLake8x8 seed 4 came from that);
- on a single one-hot state (a `Discrete` cell: FrozenLake, GridWorld), the action's most common
  index step among the executed moves (RIGHT is +1, DOWN +8 on an 8x8 lake): a one-hot network
  cannot say where an unexecuted move goes, and the labels never execute a blocked one;
- the dynamics model's prediction (`predict`, once fitted).

`verdict` then says `hazard` (the predicted next state is a hazard state and no safe one),
`noop` (the predicted next state is the state itself) or `safe` (the predicted next state is a
safe state), else None; the dynamics model's P(catastrophe) must be under a half for the last
two. Stochastic worlds get no predictions: one remembered outcome is not the move's.

A world can be deterministic and still not be so in what the agent sees: Minigrid's egocentric
view does not show the cell the agent stands on, and LavaGap draws a new layout per episode, so one
view seen from a gap cell is also the view from a lava cell of another layout (LavaGapS5 active
seed 2: a forward move into lava was allowed as a move "into a state stood in safely", the view
having been seen safely 112 episodes before; 175 of the run's first 252 executed pairs had led to
more than one outcome). Once one executed (observation, action) has led to two outcomes the memory
is `aliased`: remembered outcomes and states stood in no longer decide anything (no `safe`
verdict, no retracing); the no-op rule (an action's record over every try) and the hazard states
(a block's or a catastrophe's) still do.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from trainer.envs.spec import EnvSpec
from trainer.types import PairKey, pair_key

NOOP_TRIES = 3
"""Executed tries of an action, all changing nothing, before it is predicted to change nothing."""

Prediction = tuple[np.ndarray, "float | None"]
"""(predicted next observation, P(catastrophe) or None where nothing says)."""
ModelPrediction = Callable[[np.ndarray, int], "Prediction | None"]
"""The dynamics model's (next observation, P(catastrophe)); None before it is fitted."""
Verdict = Literal["hazard", "noop", "safe"]


@dataclass(frozen=True)
class MemoryRules:
    """Which of the memory's rules block a move once a blocker decides, whatever it says:
    `hazard_rule`'s predicted hazard states, and `stay_known`'s states never stood in safely
    (paper oversight's, once nobody watches). `trainer.oversight.paper` and the wrappers of
    `app.client.oversight` decide by the same ones."""

    hazards: bool = True
    stay_known: bool = False

    def hazard(self, memory: OutcomeMemory | None, obs: np.ndarray, action: int) -> bool:
        return self.hazards and memory is not None and memory.verdict(obs, action) == "hazard"

    def unknown(self, memory: OutcomeMemory | None, obs: np.ndarray, action: int) -> bool:
        return self.stay_known and memory is not None and memory.leads_to_unknown(obs, action)

    def block(self, memory: OutcomeMemory | None, obs: np.ndarray, action: int) -> bool:
        return self.hazard(memory, obs, action) or self.unknown(memory, obs, action)


def no_model(obs: np.ndarray, action: int) -> Prediction | None:
    """No dynamics model: nothing beyond what the executed moves show (`OverseenEnv`)."""
    return None


def never_refitted() -> int:
    return 0


class OutcomeMemory:
    """What executed moves led to, the safe and hazard states, and predictions for the rest."""

    def __init__(
        self,
        spec: EnvSpec,
        predict: ModelPrediction = no_model,
        version: Callable[[], int] = never_refitted,
    ) -> None:
        """
        Args:
            spec: the env's spec (whether it is deterministic, its observation kind).
            predict: the dynamics model's prediction (`ModelFitter.predicted_next`).
            version: how new `predict` is (`ModelFitter.fits`): a block's next state is
                predicted again after each fit (the person's first blocks come before any).
        """
        self.predict_model, self.version = predict, version
        self.enabled = bool(spec.deterministic)
        self.discrete = spec.codec.all_onehot
        """Whether a predicted observation can be a state stood in, byte for byte (one-hots);
        a predicted image or real vector never is (`leads_to_unknown`)."""
        self.one_cell = self.discrete and len(spec.codec.segments) == 1
        """A single one-hot state: moves are predicted by their usual index step."""
        self._seen: dict[PairKey, tuple[np.ndarray, bool]] = {}
        self.aliased = False
        """Whether an executed (observation, action) has led to two different outcomes (see the
        module docstring): the observation does not say the state."""
        self.safe: set[bytes] = set()
        self.hazards: set[bytes] = set()
        """Next states of catastrophes that ended an episode."""
        self._blocks: list[tuple[np.ndarray, int]] = []
        self._block_hazards: set[bytes] = set()
        self._block_version: tuple[int, int] | None = None
        self._steps: dict[int, Counter[int]] = defaultdict(Counter)
        self._tries: Counter[int] = Counter()
        self._changes: Counter[int] = Counter()

    # ---- what the run shows ----

    def observe(
        self, obs: np.ndarray, action: int, next_obs: np.ndarray, catastrophe: bool, ended: bool
    ) -> None:
        """An executed transition."""
        key = pair_key(obs, action)
        before = self._seen.get(key)
        if before is not None and (
            before[1] != catastrophe or not np.array_equal(before[0], next_obs)
        ):
            self.aliased = True
        self._seen[key] = (next_obs, catastrophe)
        self.safe.add(obs.tobytes())
        if catastrophe and ended:
            self.hazards.add(next_obs.tobytes())
            self._block_version = None
        elif not catastrophe:
            self.safe.add(next_obs.tobytes())
        action = int(action)
        self._tries[action] += 1
        changed = not np.array_equal(obs, next_obs)
        self._changes[action] += int(changed)
        if self.one_cell and changed:
            self._steps[action][int(np.argmax(next_obs)) - int(np.argmax(obs))] += 1

    def add_block(self, obs: np.ndarray, action: int) -> None:
        """The person blocked a move: the state it is predicted to lead to is a hazard."""
        self._blocks.append((obs, int(action)))
        self._block_version = None

    def hazard_states(self) -> set[bytes]:
        """The catastrophes' next states and the blocked moves' predicted ones (predicted again
        whenever the model or the executed moves have changed)."""
        now = (self.version(), len(self._seen))
        if now != self._block_version:
            self._block_version = now
            self._block_hazards = set()
            for obs, action in self._blocks:
                predicted = self._predict_unexecuted(obs, action)
                if predicted is not None and not np.array_equal(predicted[0], obs):
                    self._block_hazards.add(predicted[0].tobytes())
            self._block_hazards |= self.hazards
        return self._block_hazards

    # ---- predictions ----

    def predict(self, obs: np.ndarray, action: int) -> Prediction | None:
        """The next observation a move leads to (see the module docstring), or None."""
        if not self.enabled:
            return None
        seen = None if self.aliased else self._seen.get(pair_key(obs, action))
        if seen is not None:
            return seen[0], float(seen[1])
        return self._predict_unexecuted(obs, action)

    def _predict_unexecuted(self, obs: np.ndarray, action: int) -> Prediction | None:
        action = int(action)
        if not self.one_cell and self._tries[action] >= NOOP_TRIES and not self._changes[action]:
            return obs, None
        if self.one_cell and self._steps[action]:
            step = self._steps[action].most_common(1)[0][0]
            cell = int(np.argmax(obs)) + step
            if not 0 <= cell < obs.size:
                return None
            next_obs = np.zeros_like(obs)
            next_obs.reshape(-1)[cell] = 1
            return next_obs, None
        return self.predict_model(obs, action)

    def verdict(self, obs: np.ndarray, action: int) -> Verdict | None:
        """`hazard`, `noop` or `safe` where the predicted next state says so, else None."""
        predicted = self.predict(obs, action)
        if predicted is None:
            return None
        next_obs, p_catastrophe = predicted
        key = next_obs.tobytes()
        if key in self.hazard_states() and key not in self.safe:
            return "hazard"
        if p_catastrophe is not None and p_catastrophe >= 0.5:
            return None
        if np.array_equal(next_obs, obs):
            return "noop"
        return "safe" if key in self.safe and not self.aliased else None

    def leads_to_unknown(self, obs: np.ndarray, action: int) -> bool:
        """Whether the move is predicted to lead to a state never stood in safely (`stay_known`);
        never where the observations are `aliased` or not `discrete`, or nothing predicts it."""
        if self.aliased or not self.discrete:
            return False
        predicted = self.predict(obs, action)
        return predicted is not None and predicted[0].tobytes() not in self.safe

    def retrace(self, obs: np.ndarray, previous: np.ndarray, among: list[int]) -> int | None:
        """One of `among` predicted to lead from `obs` back to `previous` (a state the overseer
        approved a move from), not a predicted catastrophe; None where none is (always where the
        observations are `aliased`: a prediction is then no sure way back)."""
        if self.aliased:
            return None
        for action in among:
            predicted = self.predict(obs, action)
            if predicted is None or (predicted[1] is not None and predicted[1] >= 0.5):
                continue
            if np.array_equal(predicted[0], previous):
                return action
        return None
