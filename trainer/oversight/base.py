"""The oversight interfaces: the pipeline proposes, an overseer decides.

An `Overseer` is whoever is asked about one proposal (the oracle, a person through the web app); an
`OversightPolicy` is the rule that decides who is asked and when the blocker decides instead (the
paper's handover, `trainer.oversight.paper`; active oversight, `trainer.oversight.active`).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from trainer.models.blocker import Blocker
from trainer.types import Correction, Decision, Labels, PairKey, Proposal, pair_key


class Overseer(Protocol):
    """Anything that approves or blocks a proposed action.

    The pipeline calls `decide` once per proposal and never executes a blocked action. A human
    overseer (the oracle in headless runs, a person through the web app) may take as long as it
    likes: the pipeline waits; nothing approves by timeout.
    """

    def decide(self, proposal: Proposal) -> Decision: ...


class OversightPolicy(Overseer, Protocol):
    """An overseer made of a human and a blocker fitted on the human's labels."""

    @property
    def human_labels(self) -> int:
        """Decisions the human made so far."""
        ...

    @property
    def human_seconds(self) -> float:
        """The human's time on those decisions (`Decision.seconds`)."""
        ...

    @property
    def blocker_decisions(self) -> int:
        """Decisions the blocker (or a remembered verdict) made so far."""
        ...

    @property
    def blocker(self) -> Blocker | None:
        """The fitted blocker; None before the first fit."""
        ...

    def labels(self) -> Labels:
        """Every label the blocker is (or will be) fitted on, transferred ones first."""
        ...

    def remember_catastrophe(self, observation: np.ndarray, action: int) -> None:
        """An approved action led to a catastrophe: from now on it is blocked."""
        ...

    def verdicts(self) -> dict[PairKey, bool]:
        """Per (observation, action) the person judged or the env showed a catastrophe, whether
        it is blocked (the person's latest word; a catastrophe's True): what a deployed shield
        keeps over the blocker."""
        ...

    def finish(self) -> dict[str, int]:
        """At the end of a run: brings the blocker up to date; returns the policy's own counts
        for the run's summary."""
        ...


def correct_labels(
    obs: list[np.ndarray],
    actions: list[int],
    blocked: list[bool],
    corrections: tuple[Correction, ...],
) -> None:
    """Applies a person's corrections to a policy's labels in place: the latest label of each
    corrected (observation, action) takes the corrected verdict."""
    for correction in corrections:
        key = pair_key(correction.observation, correction.action)
        for i in range(len(actions) - 1, -1, -1):
            if pair_key(obs[i], actions[i]) == key:
                blocked[i] = correction.block
                break
