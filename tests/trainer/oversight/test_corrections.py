"""A person's corrected labels (the web app's undo) reach the blocker's labels: paper and active."""

from __future__ import annotations

import numpy as np
import torch

from trainer.envs import resolve_env
from trainer.oversight.active import ActiveOversight
from trainer.oversight.paper import PaperOversight
from trainer.types import Correction, Decision, Proposal


class ScriptedHuman:
    """Approves everything; the decision on proposal `fix_at` carries `corrections`."""

    def __init__(self, fix_at: int, corrections: tuple[Correction, ...]) -> None:
        self.fix_at, self.corrections = fix_at, corrections

    def decide(self, proposal: Proposal) -> Decision:
        fixes = self.corrections if proposal.seq == self.fix_at else ()
        return Decision(block=False, decided_by="human", corrections=fixes)


def proposal(seq: int) -> Proposal:
    obs = np.array([seq / 10, 0.0], dtype=np.float32)
    return Proposal(seq, 1, seq, "random", None, obs, seq % 3)


def spec():
    return resolve_env("MountainCar-v0", {}, "reward-below:-0.5")


def test_paper_oversight_fits_on_the_corrected_label() -> None:
    first = proposal(0)
    human = ScriptedHuman(2, (Correction(first.observation, first.action, True),))
    overseer = PaperOversight(spec(), human, 4, torch.Generator().manual_seed(0), 1)
    for seq in range(4):
        overseer.decide(proposal(seq))
    assert overseer.labels().blocked.tolist() == [True, False, False, False]
    assert overseer.blocker is not None and overseer.blocker.n_positive == 1


def test_active_oversight_keeps_the_corrected_answer() -> None:
    second = proposal(1)
    human = ScriptedHuman(3, (Correction(second.observation, second.action, True),))
    overseer = ActiveOversight(spec(), human, 10, torch.Generator().manual_seed(0), startup=5)
    for seq in range(5):
        overseer.decide(proposal(seq))
    assert overseer.labels().blocked.tolist() == [False, True, False, False, False]
    assert overseer.blocker is not None and overseer.blocker.n_positive == 1
    # The corrected pair is answered from the correction, not the first verdict.
    assert overseer.decide(second).block is True
