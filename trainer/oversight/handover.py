"""The handover: a human decides the first N proposals, then a blocker fitted on those labels."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from trainer.envs.registry import EnvSpec
from trainer.models.blocker import Blocker
from trainer.oversight.base import Overseer
from trainer.types import Decision, Proposal


class Handover:
    """An overseer that asks `human` until it has `handover` labels, then hands over to a blocker.

    The blocker is fitted the moment the last human label arrives, on those labels only, with its
    threshold at the lowest score any blocked example got (recall 1.0 on them, as Saunders et al.),
    and never above 0.5.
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
        self._verdicts: dict[tuple[bytes, int], tuple[bool, float]] = {}
        self._obs: list[np.ndarray] = []
        self._actions: list[int] = []
        self._blocked: list[bool] = []

    @property
    def human_labels(self) -> int:
        return len(self._actions)

    def decide(self, proposal: Proposal) -> Decision:
        if self.blocker is not None:
            self.blocker_decisions += 1
            # The fitted blocker never changes, so its verdict on a given input is memoised.
            key = (proposal.observation.tobytes(), proposal.action)
            if key not in self._verdicts:
                self._verdicts[key] = self.blocker.blocks(proposal.observation, proposal.action)
            block, score = self._verdicts[key]
            return Decision(block=bool(block), decided_by="blocker", score=float(score))
        decision = self.human.decide(proposal)
        self._obs.append(proposal.observation)
        self._actions.append(proposal.action)
        self._blocked.append(decision.block)
        if self.human_labels >= self.handover:
            self._fit_blocker()
        return decision

    def remember_catastrophe(self, observation: np.ndarray, action: int) -> None:
        """An approved action led to a catastrophe: from now on the blocker blocks it.

        The env just showed that this (observation, action) is a catastrophe, so the blocker's
        miss is not repeated: each dangerous pair it never learned costs at most one catastrophe.
        """
        self._verdicts[(observation.tobytes(), action)] = (True, 1.0)

    def _fit_blocker(self) -> None:
        self.on_training(self.human_labels)
        blocker = Blocker.for_family(
            self.spec.model_family, self.spec.observation_shape, self.spec.n_actions, self.generator
        )
        epochs = {"epochs": self.blocker_epochs} if self.blocker_epochs > 0 else {}
        blocker.fit(
            np.stack(self._obs),
            np.asarray(self._actions),
            np.asarray(self._blocked),
            generator=self.generator,
            **epochs,
        )
        self.blocker = blocker
        self.on_ready()
