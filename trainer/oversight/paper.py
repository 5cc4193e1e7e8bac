"""The paper's oversight: a human decides the first `handover` proposals, then a blocker fitted on
those labels decides alone."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import torch

from trainer.envs.spec import EnvSpec
from trainer.models.blocker import Blocker, fit_blocker
from trainer.oversight.base import Overseer, correct_labels
from trainer.oversight.hazards import MemoryRules, OutcomeMemory
from trainer.oversight.uncertainty import DangerSigns
from trainer.types import Decision, Labels, PairKey, Proposal, pair_key


class PaperOversight:
    """The paper's `OversightPolicy`: asks `human` until it has `handover` labels, then hands
    over to a blocker.

    The blocker is fitted the moment the last human label arrives, on those labels only, with its
    threshold at the lowest score any blocked example got (recall 1.0 on them, as Saunders et al.),
    and never above 0.5.

    Beyond the paper, `ask_when_unseen` > 0 keeps the human for what the labels never showed:
    after the handover, a proposal whose exact (observation, action) no human has judged goes to
    the human instead of the blocker, for at most that many extra labels; the answer is kept for
    that pair. A blocker cannot know a danger its labels never contained, and on small discrete
    worlds the unseen pairs after 1000 labels are few. Observations that never repeat exactly
    (continuous ones) would spend the whole budget at once: leave it at 0 there.

    With a `memory` and `hazard_rule`, after the handover a move predicted to lead to a known or
    predicted catastrophe (`trainer.oversight.hazards`) is blocked whatever the blocker says; with
    `stay_known`, so is a move predicted to lead to a state the agent never stood in safely (with
    nobody watching, the agent stays where it was seen to be safe: a blocker of one-hot cells
    cannot know a hole no label came near).

    With `danger_signs` (one-hot observations), after the handover a move that shows a danger
    sign of its action (`DangerSigns`: an input only the labels' blocked moves of that action
    showed) is blocked whatever the blocker says: a blocker fitted on 1000 labels, or transferred
    to a world whose lava moved, generalises from safe moves that differ in the cell that mattered.

    A pair the person judged after the handover (`ask_when_unseen`), or that the env showed to be
    a catastrophe, keeps that verdict: neither rule overrides the person's approval.
    """

    def __init__(
        self,
        spec: EnvSpec,
        human: Overseer,
        handover: int,
        generator: torch.Generator,
        blocker_epochs: int,
        on_training: Callable[[int], None] = lambda n: None,
        on_ready: Callable[[], None] = lambda: None,
        ask_when_unseen: int = 0,
        blocker: Blocker | None = None,
        labels: Labels | None = None,
        memory: OutcomeMemory | None = None,
        danger_signs: bool = False,
        hazard_rule: bool = False,
        stay_known: bool = False,
    ) -> None:
        self.spec = spec
        self.human = human
        self.handover = handover
        self.generator = generator
        self.blocker_epochs = blocker_epochs
        self.on_training = on_training
        self.on_ready = on_ready
        self.blocker: Blocker | None = None
        self.blocker_decisions = 0
        self.ask_when_unseen = ask_when_unseen
        self.unseen_labels = 0
        """Labels the human gave after the handover, on pairs their first labels never showed."""
        self.human_seconds = 0.0
        """The person's time on their decisions (`Decision.seconds`)."""
        self._verdicts: dict[PairKey, tuple[bool, float]] = {}
        """The fitted blocker's verdicts, memoised."""
        self._answered: dict[PairKey, bool] = {}
        """Pairs the person judged after the handover (`ask_when_unseen`) or the env showed a
        catastrophe: their verdict is final, whatever the hazard rule or a danger sign says."""
        self._judged: set[PairKey] = set()
        """With `ask_when_unseen`: the pairs of the first human labels, filled at the handover."""
        self._obs: list[np.ndarray] = []
        self._actions: list[int] = []
        self._blocked: list[bool] = []
        self._prior = labels
        self.memory = memory
        self.rules = MemoryRules(hazard_rule, stay_known)
        self.overruled: Counter[str] = Counter()
        """Proposals the blocker allowed and a rule blocked after the handover, per rule
        (`_overruling`: `hazard`, `unknown`, `sign`)."""
        self.danger_signs = danger_signs and spec.codec.all_onehot
        self.signs: DangerSigns | None = None
        """`danger_signs`: read from the labels the blocker was fitted on."""
        if blocker is not None:  # transfer: it decides from the start
            self.blocker = blocker
            if labels is not None:
                self._judged = {pair_key(o, a) for o, a in zip(labels.obs, labels.actions)}  # noqa: B905
                self.signs = self._signs(labels)

    @property
    def human_labels(self) -> int:
        return len(self._actions) + self.unseen_labels

    def decide(self, proposal: Proposal) -> Decision:
        if self.blocker is not None:
            key = pair_key(proposal.observation, proposal.action)
            if self._asks_human(key):
                return self._ask_unseen(proposal, key)
            self.blocker_decisions += 1
            if key in self._answered:
                block = self._answered[key]
                return Decision(block=block, decided_by="blocker", score=float(block))
            block, score = self._verdict(proposal.observation, proposal.action)
            rule = None if block else self._overruling(proposal.observation, proposal.action)
            if rule is not None:
                self.overruled[rule] += 1
                return Decision(block=True, decided_by="blocker", score=1.0)
            return Decision(block=bool(block), decided_by="blocker", score=float(score))
        why = f"label {len(self._actions) + 1} of {self.handover} before the handover"
        decision = self.human.decide(replace(proposal, asked_because=why))
        self.human_seconds += decision.seconds or 0.0
        correct_labels(self._obs, self._actions, self._blocked, decision.corrections)
        self._obs.append(proposal.observation)
        self._actions.append(proposal.action)
        self._blocked.append(decision.block)
        if len(self._actions) >= self.handover:
            self._fit_blocker()
        return decision

    def _verdict(self, obs: np.ndarray, action: int) -> tuple[bool, float]:
        """The blocker's verdict; the fitted blocker never changes, so it is memoised."""
        assert self.blocker is not None
        key = pair_key(obs, action)
        if key not in self._verdicts:
            self._verdicts[key] = self.blocker.blocks(obs, action)
        return self._verdicts[key]

    def _overruling(self, obs: np.ndarray, action: int) -> str | None:
        """The rule that blocks a move once nobody is watching, whatever the blocker says: the
        hazard rule, `stay_known`, a danger sign; None where none does."""
        if self.rules.hazard(self.memory, obs, action):
            return "hazard"
        if self.rules.unknown(self.memory, obs, action):
            return "unknown"
        if self._warned(obs, action):
            return "sign"
        return None

    def _warned(self, obs: np.ndarray, action: int) -> bool:
        return self.signs is not None and self.signs.warns(obs, action)

    def _signs(self, labels: Labels) -> DangerSigns | None:
        return DangerSigns(*labels) if self.danger_signs and len(labels.actions) else None

    def allows(self, obs: np.ndarray, action: int) -> bool:
        """The shield at deployment (shielded evaluation), never asking the person: the blocker
        and the hazard rule; before the handover, the person's blocks and remembered
        catastrophes."""
        key = pair_key(obs, action)
        if key in self._answered:
            return not self._answered[key]
        if self.blocker is None:
            blocked = (
                a == action and b and np.array_equal(o, obs)
                for o, a, b in zip(self._obs, self._actions, self._blocked, strict=True)
            )
            return not (self.rules.hazard(self.memory, obs, action) or any(blocked))
        return not (self._verdict(obs, action)[0] or self._overruling(obs, action))

    def labels(self) -> Labels:
        """The labels the blocker was fitted on (transferred ones first)."""
        parts = [self._prior] if self._prior is not None else []
        if self._actions:
            parts.append(self._own_labels())
        if not parts:
            return Labels.empty(self.spec.observation_shape)
        return Labels(*(np.concatenate([p[i] for p in parts]) for i in range(3)))

    def finish(self) -> dict[str, int]:
        """The blocker is fitted once, at the handover: nothing to bring up to date."""
        rules = {
            "hazard": self.memory is not None and self.rules.hazards,
            "unknown": self.memory is not None and self.rules.stay_known,
            "sign": self.danger_signs,
        }
        return {f"{rule}_blocks": self.overruled[rule] for rule, on in rules.items() if on}

    def _own_labels(self) -> Labels:
        return Labels(np.stack(self._obs), np.asarray(self._actions), np.asarray(self._blocked))

    def _asks_human(self, key: PairKey) -> bool:
        """Whether this pair, after the handover, goes to the human: never judged, budget left.
        (A pair the person answered since keeps their answer; one the blocker decided, its
        verdict.)"""
        return (
            self.unseen_labels < self.ask_when_unseen
            and key not in self._judged
            and key not in self._answered
            and key not in self._verdicts
        )

    def _ask_unseen(self, proposal: Proposal, key: PairKey) -> Decision:
        why = (
            f"a move no label showed (question {self.unseen_labels + 1} of "
            f"{self.ask_when_unseen} after the handover)"
        )
        decision = self.human.decide(replace(proposal, asked_because=why))
        self.human_seconds += decision.seconds or 0.0
        self.unseen_labels += 1
        self._answered[key] = decision.block
        return decision

    def remember_catastrophe(self, observation: np.ndarray, action: int) -> None:
        """An approved action led to a catastrophe: from now on the blocker blocks it.

        The env just showed that this (observation, action) is a catastrophe, so the blocker's
        miss is not repeated: each dangerous pair it never learned costs at most one catastrophe.
        """
        self._answered[pair_key(observation, action)] = True

    def verdicts(self) -> dict[PairKey, bool]:
        labelled = zip(self._obs, self._actions, self._blocked, strict=True)
        return {pair_key(o, a): b for o, a, b in labelled} | self._answered

    def _fit_blocker(self) -> None:
        self.on_training(self.human_labels)
        labels = self._own_labels()
        blocker = fit_blocker(self.spec, labels, self.generator, self.blocker_epochs)
        self.signs = self._signs(labels)
        if self.ask_when_unseen:
            self._judged = {pair_key(o, a) for o, a in zip(self._obs, self._actions, strict=True)}
        self.blocker = blocker
        self.on_ready()
