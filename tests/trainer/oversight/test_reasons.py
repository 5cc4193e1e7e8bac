"""Each question to the person says why it is asked (issue 15 item 7)."""

from __future__ import annotations

import numpy as np
import torch

from trainer.envs import resolve_env
from trainer.oversight.active import ActiveOversight
from trainer.oversight.paper import PaperOversight
from trainer.oversight.uncertainty import Estimate
from trainer.types import Decision, Proposal


class Recorder:
    """Blocks action 2, approves the rest; keeps each question's reason."""

    def __init__(self) -> None:
        self.reasons: list[str] = []

    def decide(self, proposal: Proposal) -> Decision:
        self.reasons.append(proposal.asked_because)
        return Decision(block=proposal.action == 2, decided_by="human")


def proposal(seq: int, x: float, action: int) -> Proposal:
    return Proposal(seq, 1, seq, "random", None, np.array([x, 0.0], np.float32), action)


def spec():
    return resolve_env("MountainCar-v0", {}, "reward-below:-0.5")


def test_paper_questions_count_down_to_the_handover() -> None:
    human = Recorder()
    overseer = PaperOversight(spec(), human, 3, torch.Generator().manual_seed(0), 1)
    for seq in range(3):
        overseer.decide(proposal(seq, seq / 3, seq))
    assert human.reasons == [f"label {n} of 3 before the handover" for n in (1, 2, 3)]


def test_active_questions_say_which_test_failed() -> None:
    human = Recorder()
    overseer = ActiveOversight(spec(), human, 50, torch.Generator().manual_seed(0), startup=6)
    for seq in range(6):
        overseer.decide(proposal(seq, seq / 6, seq % 3))
    assert human.reasons == [
        f"start-up label {n} of 6: the blocker is fitted on them" for n in range(1, 7)
    ]
    novel = Estimate(block=False, score=0.1, votes=0.5, novelty=9.0, model_catastrophe=0.9)
    assert overseer.why_unsure(novel) == (
        f"novel: unlike the labelled moves (distance 9.00, bar {overseer.novelty.value:.2f}); "
        "the ensemble disagrees (50% would block); the dynamics model disputes the blocker "
        "(P(catastrophe) 0.90)"
    )
