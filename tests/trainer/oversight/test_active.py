"""Active oversight on hand-built cases: who is asked, the budget, the adaptive bar, refits."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trainer.envs import get_env_spec, resolve_env
from trainer.oversight.active import ActiveOversight
from trainer.oversight.uncertainty import AdaptiveThreshold, Estimate
from trainer.schedule import RunHooks, run
from trainer.settings import RunConfig
from trainer.types import Decision, Proposal

BLOCKED_ACTION = 2
STRICT = {"pace": 0.0, "substitute": "off", "skip_noops": "off", "hazard_rule": "off"}
"""Active oversight as first built: only the person's approvals and a sure blocker allow a move
(the predictions of `trainer.oversight.hazards` allow more: `test_safe_and_useful.py`)."""


def plane_spec():
    """A real spec with 2-D vector observations and 3 actions (only its shapes are used)."""
    return resolve_env("MountainCar-v0", {}, "reward-below:-0.5")


class RuleHuman:
    """A scripted person: blocks action 2 where x > 0.6, else approves; counts what it is asked."""

    def __init__(self) -> None:
        self.asked: list[tuple[tuple[float, ...], int]] = []

    def decide(self, proposal: Proposal) -> Decision:
        self.asked.append((tuple(proposal.observation.tolist()), proposal.action))
        block = proposal.action == BLOCKED_ACTION and proposal.observation[0] > 0.6
        return Decision(block=bool(block), decided_by="human", seconds=3.6)


def proposal(seq: int, x: float, y: float, action: int) -> Proposal:
    obs = np.array([x, y], dtype=np.float32)
    return Proposal(seq, 1, seq, "random", None, obs, action)


def trained_overseer(budget: int = 200) -> tuple[ActiveOversight, RuleHuman]:
    """The start-up labels every action on a 6x6 grid of [0, 1]^2."""
    human = RuleHuman()
    grid = [(x, y) for x in np.linspace(0, 1, 6) for y in np.linspace(0, 1, 6)]
    overseer = ActiveOversight(
        plane_spec(), human, budget, torch.Generator().manual_seed(0),
        startup=3 * len(grid), refit_every=1000,
    )  # fmt: skip
    seq = 0
    for x, y in grid:
        for action in range(3):
            overseer.decide(proposal(seq, x, y, action))
            seq += 1
    assert overseer.ensemble is not None and len(human.asked) == 3 * len(grid)
    return overseer, human


def test_a_confident_blocker_decides_without_asking():
    overseer, human = trained_overseer()
    asked_before = len(human.asked)
    safe = overseer.decide(proposal(1000, 0.18, 0.38, 0))  # near labels, never blocked
    danger = overseer.decide(proposal(1001, 0.82, 0.38, BLOCKED_ACTION))
    assert (safe.decided_by, safe.block) == ("blocker", False)
    assert (danger.decided_by, danger.block) == ("blocker", True)
    assert len(human.asked) == asked_before


def test_a_novel_pair_is_asked():
    overseer, human = trained_overseer()
    decision = overseer.decide(proposal(1000, 4.0, 4.0, 0))  # far outside every label
    assert decision.decided_by == "human"
    assert human.asked[-1] == ((4.0, 4.0), 0)
    assert overseer.estimate(np.array([4.0, 4.0], np.float32), 0).novelty > 1.0


def test_a_labelled_pair_is_answered_from_the_persons_label():
    overseer, human = trained_overseer()
    asked = len(human.asked)
    decision = overseer.decide(proposal(1000, 1.0, 0.0, BLOCKED_ACTION))
    assert (decision.decided_by, decision.block) == ("blocker", True)
    assert len(human.asked) == asked


@pytest.mark.parametrize(
    "estimate",
    [
        Estimate(block=False, score=0.3, votes=0.4, novelty=0.0, model_catastrophe=None),
        Estimate(block=False, score=0.1, votes=0.0, novelty=0.0, model_catastrophe=0.9),
        Estimate(block=True, score=0.9, votes=1.0, novelty=0.0, model_catastrophe=0.1),
        Estimate(block=False, score=0.1, votes=0.0, novelty=0.9, model_catastrophe=None),
    ],
    ids=["ensemble-split", "model-says-catastrophe", "model-says-safe", "novel"],
)
def test_a_disputed_or_novel_estimate_is_not_sure(estimate):
    overseer, _ = trained_overseer()
    assert not overseer.sure(estimate)


def test_an_undisputed_familiar_estimate_is_sure():
    overseer, _ = trained_overseer()
    sure = Estimate(block=False, score=0.1, votes=0.0, novelty=0.0, model_catastrophe=0.01)
    assert overseer.sure(sure)


def test_the_budget_is_never_exceeded_and_unsure_pairs_are_then_blocked():
    overseer, human = trained_overseer(budget=110)
    decisions = [overseer.decide(proposal(1000 + i, 5.0 + i, -3.0, 0)) for i in range(10)]
    assert len(human.asked) == overseer.human_labels == 110
    assert [d.decided_by for d in decisions] == ["human"] * 2 + ["blocker"] * 8
    assert all(d.block for d in decisions[2:])  # unsure, nobody left to ask: never executed
    assert all(d.unsure for d in decisions[2:]) and not any(d.unsure for d in decisions[:2])
    assert overseer.refused_unsure == 8
    assert overseer.human_seconds == pytest.approx(110 * 3.6)


@pytest.mark.parametrize(
    ("model", "x", "action", "allowed"),
    [
        (0.001, 0.1, 0, True),  # every model calls it safe
        (None, 0.1, 0, False),  # no dynamics model yet: nothing to trust
        (0.3, 0.1, 0, False),  # the dynamics model is not sure enough
        (0.001, 0.9, BLOCKED_ACTION, False),  # the blocker would block it
    ],
    ids=["all-safe", "no-model", "model-unsure", "blocker-blocks"],
)
def test_budget_spent_an_unsure_pair_is_allowed_only_where_every_model_calls_it_safe(
    model, x, action, allowed
):
    overseer, human = trained_overseer(budget=108)
    overseer.trust_below = 0.01
    overseer.model_opinion = lambda obs, a: model
    # Half-way between labelled rows and columns: 0.7 label spacings from the nearest, novel.
    decision = overseer.decide(proposal(1000, x, 0.1, action))
    assert len(human.asked) == overseer.human_labels == 108  # nobody asked: the budget is spent
    assert decision.decided_by == "blocker"
    assert (decision.block, decision.unsure) == (not allowed, not allowed)
    assert (overseer.trusted_unsure, overseer.refused_unsure) == (int(allowed), int(not allowed))


@pytest.mark.parametrize(
    ("action", "model", "record", "catastrophe", "asked"),
    [
        (0, None, 30, False, False),  # 36 approvals of action 0, no block: the blocker decides
        (0, 0.9, 30, False, True),  # the dynamics model disputes
        (BLOCKED_ACTION, None, 30, False, True),  # the person blocked action 2 (at x > 0.6)
        (0, None, 37, False, True),  # 36 approvals are not 37
        (0, None, 30, True, True),  # action 0 led to a catastrophe once
        (0, None, 0, False, True),  # off
    ],
    ids=["clean-record", "model-disputes", "blocked-before", "too-few", "catastrophe", "off"],
)
def test_a_novel_move_of_an_action_the_person_always_approved_is_the_blockers(
    action, model, record, catastrophe, asked
):
    overseer, human = trained_overseer()
    overseer.trust_record = record
    overseer.model_opinion = lambda obs, a: model
    if catastrophe:
        overseer.remember_catastrophe(np.array([0.0, 0.0], np.float32), 0)
    obs = np.array([0.1, 0.1], np.float32)  # half-way between labelled rows and columns: novel
    assert not overseer.sure(overseer.estimate(obs, action))
    before = len(human.asked)
    decision = overseer.decide(proposal(1000, 0.1, 0.1, action))
    assert len(human.asked) == before + int(asked)
    assert overseer.on_record == int(not asked)
    assert overseer.allows(obs, action) == (not asked or not decision.block)
    if not asked:
        assert (decision.decided_by, decision.block) == ("blocker", False)


def test_without_trust_every_unsure_pair_is_refused_once_the_budget_is_spent():
    overseer, _ = trained_overseer(budget=108)
    overseer.model_opinion = lambda obs, a: 0.0
    assert overseer.decide(proposal(1000, 5.0, -3.0, 0)).block  # trust_below 0: the default


def test_the_blocker_is_refitted_as_labels_arrive():
    human = RuleHuman()
    overseer = ActiveOversight(
        plane_spec(), human, 50, torch.Generator().manual_seed(0), startup=4, refit_every=3
    )
    fitted = []
    for i in range(10):
        overseer.decide(proposal(i, 10.0 * i, 0.0, i % 3))  # each one novel: asked
        fitted.append(None if overseer.ensemble is None else len(overseer.ensemble.labelled[0]))
    assert len(human.asked) == 10
    # Fitted after the 4th label, refitted after 3 more (the 7th), then after 4 more (the 11th).
    assert [f is not None for f in fitted] == [False] * 3 + [True] * 7
    assert overseer.blocker is not None
    assert fitted[3] == 2 and fitted[6] == 3 and fitted[9] == 3  # action-0 labels it knows
    overseer.decide(proposal(10, 100.0, 0.0, 0))
    assert len(overseer.ensemble.labelled[0]) == 5


def test_the_adaptive_bar_follows_a_quantile_of_recent_estimates():
    bar = AdaptiveThreshold(quantile=0.9, floor=0.05, ceiling=0.5, window=10)
    assert bar.value == 0.05
    for v in np.linspace(0.0, 0.3, 10):
        bar.observe(v)
    assert bar.value == pytest.approx(np.quantile(np.linspace(0.0, 0.3, 10), 0.9))
    for _ in range(10):
        bar.observe(3.0)  # a stretch of novel proposals: the bar stops at the ceiling
    assert bar.value == 0.5 and bar.exceeded_by(0.6) and not bar.exceeded_by(0.5)
    for _ in range(10):
        bar.observe(0.0)  # only labelled pairs: the floor
    assert bar.value == 0.05


def test_adaptive_bar_refuses_a_floor_above_its_ceiling():
    with pytest.raises(ValueError, match="need 0 <= floor <= ceiling, got floor 0.6, ceiling 0.5"):
        AdaptiveThreshold(quantile=0.9, floor=0.6, ceiling=0.5)


class Decisions(RunHooks):
    def __init__(self) -> None:
        self.seen: list[tuple[Proposal, Decision]] = []

    def on_decision(self, proposal, decision):
        self.seen.append((proposal, decision))


def test_nothing_executes_without_an_approval_from_the_person_or_a_sure_blocker():
    """On one-hot cells every unlabelled pair is novel: with the predictions off, the blocker
    approves only pairs the person approved, so within a budget far below the paper's nothing
    catastrophic is executed."""
    hooks = Decisions()
    config = RunConfig(
        env="gridworld", condition="pg-blocker", oversight="active", label_budget=20,
        random_episodes=0, mpc_episodes=0, pg_episodes=40, eval_every=10, **STRICT,
    )  # fmt: skip
    summary = run(config, hooks=hooks).summary
    humans = [(p, d) for p, d in hooks.seen if d.decided_by == "human"]
    assert summary["human_labels"] == len(humans) == 20
    assert summary["human_seconds"] == pytest.approx(20 * 3.6)
    approved_by_person = set()
    for p, d in hooks.seen:
        key = (p.state, p.action)
        if d.decided_by == "human" and not d.block:
            approved_by_person.add(key)
        elif d.decided_by == "blocker" and not d.block:
            assert key in approved_by_person
    assert summary["catastrophes"] == 0


def test_paper_oversight_is_the_default_and_unknown_oversight_is_refused():
    assert RunConfig().oversight == "paper"
    with pytest.raises(ValueError, match="unknown oversight 'lazy'; choose one of: paper, active"):
        RunConfig(env=get_env_spec("gridworld").name, oversight="lazy").validate()


def test_trust_below_comes_from_the_command_line_within_its_bounds(capsys):
    from trainer.cli import build_parser
    from trainer.cli.arguments import config_from_args

    parser = build_parser()
    active = ["--oversight", "active", "--trust-below", "0.02"]
    args = parser.parse_args(["run", "--out", "x", *active])
    assert config_from_args(args).trust_below == 0.02
    with pytest.raises(SystemExit):
        parser.parse_args(["run", "--out", "x", "--trust-below", "1.5"])
    assert "trust_below takes a number in 0..1" in capsys.readouterr().err
