"""Safe and useful on small budgets (issue 17): never stall, spend labels where they matter,
generalise hazards through the model, evaluate with the shield in the loop."""

from __future__ import annotations

import csv
import functools
import json

import numpy as np
import pytest
import torch

from trainer.agents import MPCAgent
from trainer.envs import resolve_env
from trainer.models.blocker import fit_blocker
from trainer.models.dynamics import DynamicsModel
from trainer.oversight.active import RECORD_APPROVALS, RECURRING_REFUSALS, ActiveOversight
from trainer.oversight.gate import OversightGate, Situation
from trainer.oversight.hazards import OutcomeMemory
from trainer.oversight.oracle import OracleOverseer
from trainer.oversight.paper import PaperOversight
from trainer.oversight.uncertainty import DangerSigns
from trainer.planning.graph import GraphSearchMPC
from trainer.planning.mpc import RandomShootingMPC
from trainer.planning.tabulated import ModelTable
from trainer.results import METRIC_COLUMNS, SHIELDED_COLUMNS, save_run
from trainer.schedule import (
    RunHooks,
    block_ranking,
    evaluate,
    evaluate_shielded,
    model_fitter,
    outcome_memory,
    oversight_policy,
    run,
    views_aliased,
)
from trainer.settings import RunConfig
from trainer.transfer import Learned
from trainer.types import Decision, Labels, Outcome, Proposal

LEFT, DOWN, RIGHT, UP = range(4)
CORRIDOR = {"desc": ["HFSFG"], "is_slippery": False}
"""A tiny corridor: a hole at cell 0, the start at 2, the goal at 4 (UP and DOWN change nothing)."""
LAKE8 = {"is_slippery": False}


def corridor_spec():
    return resolve_env("FrozenLake-v1", CORRIDOR, "terminated-without-reward")


def lake8_spec():
    return resolve_env("FrozenLake8x8-v1", LAKE8, "terminated-without-reward")


class CountingHuman:
    """The oracle, counting what it is asked."""

    def __init__(self, spec) -> None:
        self.oracle, self.asked = OracleOverseer(spec), []

    def decide(self, proposal: Proposal) -> Decision:
        self.asked.append((int(np.argmax(proposal.observation)), proposal.action))
        return self.oracle.decide(proposal)


class Scripted:
    """Proposes its preferences in order, skipping the excluded ones."""

    def __init__(self) -> None:
        self.preferences: list[int] = []

    def act(self, obs, excluded):
        return next((a for a in self.preferences if a not in excluded), None)


def cell(spec, index: int) -> np.ndarray:
    return spec.codec.encode(index)


def proposal(spec, index: int, action: int, episode: int = 1, seq: int = 0) -> Proposal:
    return Proposal(seq, episode, 0, "pg", index, cell(spec, index), action)


# ---- 1. never stall ----


def corridor_walk(substitute: bool) -> tuple[list[int | None], OversightGate]:
    """Three labels (RIGHT, LEFT, LEFT from the start), then stuck beside the hole: every move at
    cell 1 is unjudged, and the budget is spent."""
    spec = corridor_spec()
    memory = OutcomeMemory(spec)
    oversight = ActiveOversight(
        spec, CountingHuman(spec), 3, torch.Generator().manual_seed(0), startup=3, memory=memory
    )
    gate = OversightGate(
        oversight, lambda p, d: None, memory.add_block, memory.retrace if substitute else None
    )
    env, agent = spec.make(), Scripted()
    raw, _ = env.reset(seed=0)
    executed: list[int | None] = []
    previous = None
    for step, preferences in enumerate([[RIGHT], [LEFT], [LEFT], [LEFT, DOWN, UP, RIGHT]]):
        agent.preferences = preferences
        obs = spec.codec.encode(raw)
        where = Situation(1, step, "pg", int(raw), 0, tuple(a for a in executed if a is not None))
        action, _ = gate.approved_action(agent, obs, where, previous)
        executed.append(action)
        if action is None:
            break
        raw, _, terminated, _, _ = env.step(action)
        memory.observe(obs, action, spec.codec.encode(raw), False, terminated)
        previous = obs
    return executed, gate


def test_a_spent_budget_no_longer_freezes_the_agent():
    """Without a substitute the episode ends beside the hole; with one the agent retraces to the
    cell it came from (RIGHT, predicted from the RIGHT it took before), a move it knows."""
    frozen, gate = corridor_walk(substitute=False)
    assert frozen == [RIGHT, LEFT, LEFT, None]
    assert (gate.stalls, gate.substitutes) == (1, 0)
    moved, gate = corridor_walk(substitute=True)
    assert moved == [RIGHT, LEFT, LEFT, RIGHT]
    assert (gate.stalls, gate.substitutes) == (0, 1)
    assert gate.oversight.human_labels == 3


def test_a_substitute_is_never_a_move_the_person_blocked():
    spec = corridor_spec()
    memory = OutcomeMemory(spec)
    start, beside = cell(spec, 2), cell(spec, 1)
    memory.observe(start, RIGHT, cell(spec, 3), False, False)
    assert memory.retrace(beside, start, [RIGHT]) == RIGHT
    assert memory.retrace(beside, start, [LEFT, UP]) is None  # RIGHT was not merely unsure


DETOUR = ["FFHFF", "SFHFG", "FFHFF", "FFFFF"]
"""The start at 5, the goal at 9; the straight way passes the hole at 7, the way around it the
bottom row (7 moves from cell 6, against 3 through the hole or 5 stepping back and through)."""
BELIEVED = ["FFHFF", "SFFFG", "FFHFF", "FFFFF"]
"""The model's map of DETOUR: the hole at 7 is ice."""
DETOUR_REWARD = {Outcome.STEP: 0.0, Outcome.GOAL: 1.0, Outcome.CATASTROPHE: -20.0}
"""The planning reward on DETOUR."""


def detour_spec():
    return resolve_env(
        "FrozenLake-v1", {"desc": DETOUR, "is_slippery": False}, "terminated-without-reward"
    )


class BelievedLake(DynamicsModel):
    """A lake's true dynamics on another map: the model of a world it has some cells wrong in."""

    def __init__(self, desc: list[str]) -> None:
        env = resolve_env(
            "FrozenLake-v1", {"desc": desc, "is_slippery": False}, "terminated-without-reward"
        ).make()
        self.table = env.unwrapped.P
        super().__init__((len(self.table),), 4)

    def predict_with_reward(self, obs, actions):
        next_obs, logits = torch.zeros(len(obs), obs.shape[1]), torch.zeros(len(obs), 3)
        for i, (cell_, action) in enumerate(
            zip(obs.argmax(1).tolist(), actions.tolist(), strict=True)
        ):
            ((_, to, reward, done),) = self.table[cell_][action]
            next_obs[i, to] = 1.0
            logits[i, Outcome.CATASTROPHE if done and reward <= 0 else int(done)] = 1.0
        return next_obs, logits, None


class HoleGuard:
    """Blocks exactly the moves into a hole of the true map (as the blocker, sure of it)."""

    def __init__(self, desc: list[str]) -> None:
        self.lake = BelievedLake(desc)

    def decide(self, proposal: Proposal) -> Decision:
        ((_, _, reward, done),) = self.lake.table[int(proposal.state)][proposal.action]
        return Decision(block=done and reward <= 0, decided_by="blocker")


@pytest.mark.parametrize("plan_around", [True, False], ids=["plan-around", "propose-again"])
def test_the_mpc_plans_around_a_move_the_overseer_blocked(plan_around):
    """The model believes the hole at 7 is ice, so the shortest plan passes it. Told of the
    block, the MPC takes the way around; not told, it steps back and plans through the hole
    again at every visit, until the time limit (FrozenLake8x8 active seed 0: all 150 MPC
    episodes ended so, DOWN into the hole at 41 blocked at each visit of 33)."""
    spec = detour_spec()
    agent = MPCAgent(
        GraphSearchMPC(ModelTable.exact(BelievedLake(BELIEVED), DETOUR_REWARD), 16),
        np.random.default_rng(0),
    )
    gate = OversightGate(
        HoleGuard(DETOUR),
        lambda p, d: None,
        lambda o, a: None,
        None,
        agent.forbid if plan_around else None,
    )
    env = spec.make()
    raw, _ = env.reset(seed=0)
    path, reward = [int(raw)], 0.0
    for step in range(40):
        action, _ = gate.approved_action(
            agent, spec.codec.encode(raw), Situation(1, step, "mpc", int(raw), 0, ())
        )
        raw, reward, terminated, _, _ = env.step(action)
        path.append(int(raw))
        if terminated:
            break
    if plan_around:
        assert (reward, len(path) - 1, path[:6]) == (1.0, 8, [5, 6, 11, 16, 17, 18])  # shortest
    else:
        assert reward == 0.0 and len(path) == 41 and 7 not in path
        assert path.count(6) >= 10  # back at the cell before the hole again and again


def test_random_shooting_on_a_table_plans_around_a_blocked_move_too():
    """The planner of images (Island) rolls out on a table of the model as well: a forbidden
    move scores the catastrophe from then on, the other moves as before."""
    spec = detour_spec()
    table = ModelTable.exact(BelievedLake(BELIEVED), DETOUR_REWARD)
    mpc = RandomShootingMPC(
        table.step,
        4,
        DETOUR_REWARD,
        4,
        400,
        torch.Generator().manual_seed(0),
        table.encode,
        table=table,
    )
    beside = spec.codec.encode(6)
    before = mpc.first_action_scores(beside)
    assert before[RIGHT] == 1.0  # through the hole the model believes is ice: 3 moves to the goal
    mpc.forbid(beside, RIGHT)
    after = mpc.first_action_scores(beside)
    assert after[RIGHT] == -20.0
    np.testing.assert_array_equal(np.delete(after, RIGHT), np.delete(before, RIGHT))


# ---- 2. spend the budget where it matters ----


TOGGLE, FORWARD = 5, 2
"""Minigrid's actions: `toggle` changes nothing on LavaGap (no door), `forward` moves."""


def lava_views():
    """LavaGapS5's first view, and the view one step forward (a different observation)."""
    spec = resolve_env("minigrid:MiniGrid-LavaGapS5-v0", None, "terminated-without-reward")
    env = spec.make()
    first, _ = env.reset(seed=0)
    moved, *_ = env.step(FORWARD)
    env.close()
    return spec, spec.codec.encode(first), spec.codec.encode(moved)


def test_a_no_op_move_is_not_asked():
    """A move that changed nothing on every try (`toggle` on LavaGap) is allowed unasked, in a
    view it was never tried in."""
    spec, first, moved = lava_views()
    asked = {}
    for skip in (False, True):
        memory = OutcomeMemory(spec)
        memory.observe(first, FORWARD, moved, False, False)
        for _ in range(3):
            memory.observe(first, TOGGLE, first, False, False)
        human = CountingHuman(spec)
        oversight = ActiveOversight(
            spec, human, 10, torch.Generator().manual_seed(0), startup=10, memory=memory,
            skip_noops=skip,
        )  # fmt: skip
        decision = oversight.decide(Proposal(0, 1, 1, "random", None, moved, TOGGLE))
        assert not decision.block
        asked[skip] = (len(human.asked), decision.decided_by, oversight.predicted["noop"])
    assert asked[False] == (1, "human", 0)
    assert asked[True] == (0, "blocker", 1)


def test_a_move_that_met_a_wall_is_no_no_op_elsewhere():
    """On a one-hot lake, UP tried only along the top row changed nothing (the edge); below, UP
    from cell 27 leads into the hole at 19: it must be asked, not skipped as a no-op (FrozenLake8x8
    active seed 4's one catastrophe, episode 1)."""
    spec = lake8_spec()
    memory = OutcomeMemory(spec)
    for index in (1, 1, 2, 2, 2):  # the run's five tries of UP, from cells 1 and 2
        memory.observe(cell(spec, index), UP, cell(spec, index), False, False)
    assert memory.verdict(cell(spec, 27), UP) is None
    assert memory.verdict(cell(spec, 2), UP) == "noop"  # where it was tried: its own outcome
    human = CountingHuman(spec)
    oversight = ActiveOversight(
        spec, human, 10, torch.Generator().manual_seed(0), startup=10, memory=memory,
        skip_noops=True, hazard_rule=True,
    )  # fmt: skip
    decision = oversight.decide(proposal(spec, 27, UP))
    assert (decision.decided_by, human.asked) == ("human", [(27, UP)])


def paced_overseer(
    pace: float, ask_recurring: int = 0, memory: OutcomeMemory | None = None
) -> tuple[ActiveOversight, CountingHuman]:
    spec = lake8_spec()
    human = CountingHuman(spec)
    oversight = ActiveOversight(
        spec, human, 20, torch.Generator().manual_seed(0), startup=3, pace=pace,
        pace_episodes=100, ask_recurring=ask_recurring, memory=memory,
        recurring_when=None if memory is None else views_aliased(memory),
    )  # fmt: skip
    return oversight, human


@pytest.mark.parametrize(("pace", "early", "late"), [(0.0, 20, False), (0.5, 10, True)])
def test_pacing_leaves_budget_for_late_novel_pairs(pace, early, late):
    """Every (cell, move) of the lake is novel to a one-hot blocker: first come, the first 20
    spend the budget in episode 1; paced, half of it waits for the rest of the run."""
    oversight, human = paced_overseer(pace)
    for seq, (index, action) in enumerate((i, a) for i in range(0, 30) for a in (DOWN, RIGHT)):
        oversight.decide(proposal(lake8_spec(), index, action, episode=1, seq=seq))
    assert oversight.human_labels == early
    decision = oversight.decide(proposal(lake8_spec(), 40, RIGHT, episode=100, seq=99))
    assert (decision.decided_by == "human") is late
    assert oversight.allowance(1) == (20 if pace == 0 else 10)


def scheduled_oversight(config: RunConfig, with_memory: bool = False) -> ActiveOversight:
    """The active oversight a run of `config` decides by, as `schedule.run` builds it."""
    spec, gen = config.spec(), torch.Generator().manual_seed(0)
    fitter = model_fitter(config, spec, gen)
    memory = outcome_memory(config, spec, fitter) if with_memory else None
    oversight = oversight_policy(config, spec, None, gen, fitter, RunHooks(), Learned(), memory)
    assert isinstance(oversight, ActiveOversight)
    return oversight


@pytest.mark.parametrize(
    ("condition", "pace_episodes", "by_episode_200"),
    [("hybrid-blocker", 0, 150), ("pg-blocker", 0, 87), ("hybrid-blocker", 1200, 87)],
)
def test_a_hybrid_paces_its_labels_over_its_random_and_mpc_phases(
    condition, pace_episodes, by_episode_200
):
    """By default the held-back half of the budget is all released when a Hybrid's MPC phase
    ends (episode 200), where its planner learns the way; over the whole run (1200 episodes)
    Island's MPC phase had 29 of its 50 labels then, and found the goal on 1 of 5 seeds."""
    config = RunConfig(
        env="FrozenLake8x8-v1", env_kwargs=LAKE8, catastrophe="terminated-without-reward",
        condition=condition, oversight="active", label_budget=150, pace_episodes=pace_episodes,
    )  # fmt: skip
    oversight = scheduled_oversight(config)
    assert oversight.allowance(0) == 75  # half held back at the start, whatever the horizon
    assert oversight.allowance(200) == by_episode_200


@pytest.mark.parametrize(
    ("env", "condition", "pace", "held_at_start"),
    [
        ("island", "hybrid-blocker", None, 0),
        ("island", "pg-blocker", None, 10),
        ("gridworld", "hybrid-blocker", None, 25),
        ("gridworld", "pg-blocker", None, 25),
        ("island", "hybrid-blocker", 0.5, 25),
        ("gridworld", "hybrid-blocker", 0.0, 0),
    ],
)
def test_pace_auto_spends_an_image_worlds_budget_first_come(env, condition, pace, held_at_start):
    """`pace` auto holds half the budget back on vector observations; on images, where the
    outcome memory decides no move unasked and a held-back label is a refused move, none for a
    Hybrid (Island Hybrid at 0.5: the MPC phase never at the goal on 2 of 10 seeds) and
    `PACE_AUTO_IMAGES_PG` for a PG run, whose held-back labels `ask_recurring` spends on the moves
    its policy keeps being refused (Island PG + blocker, 20 seeds: the optimum on 15 against 10
    first come). A value set is kept."""
    config = RunConfig(
        env=env, condition=condition, oversight="active",
        **({} if pace is None else {"pace": pace}),
    )  # fmt: skip
    oversight = scheduled_oversight(config)
    assert config.label_budget - oversight.allowance(0) == held_at_start


@pytest.mark.parametrize(("env", "from_the_start"), [("island", True), ("gridworld", False)])
def test_ask_recurring_auto_asks_from_the_start_on_images(env, from_the_start):
    """`ask_recurring` auto: on images (where the outcome memory never decides for the person)
    from the first proposal; on vectors once the views are found aliased, not before."""
    config = RunConfig(env=env, condition="pg-blocker", oversight="active")
    oversight = scheduled_oversight(config, with_memory=True)
    assert oversight.ask_recurring == RECURRING_REFUSALS
    asks_now = oversight.recurring_when is None or oversight.recurring_when()
    assert asks_now == from_the_start


@pytest.mark.parametrize(
    ("oversight", "trust_record", "approvals", "when_aliased", "before_aliased"),
    [
        ("active", "auto", RECORD_APPROVALS, True, False),
        ("active", "on", RECORD_APPROVALS, True, True),
        ("active", "off", 0, False, False),
    ],
)
def test_trust_record_auto_waits_for_views_that_alias(
    oversight, trust_record, approvals, when_aliased, before_aliased
):
    """`trust_record` auto: a clean record counts once the views are found aliased (every view
    a Minigrid turn shows is then a novel pair), not where the observation is the state."""
    config = RunConfig(
        env="FrozenLake8x8-v1", env_kwargs=LAKE8, catastrophe="terminated-without-reward",
        condition="hybrid-blocker", oversight=oversight, trust_record=trust_record,
    )  # fmt: skip
    active = scheduled_oversight(config, with_memory=True)
    assert active.trust_record == approvals

    def applies() -> bool:
        return active.trust_record > 0 and (active.record_when is None or active.record_when())

    assert applies() == before_aliased
    assert active.memory is not None
    spec = active.spec
    active.memory.observe(cell(spec, 0), RIGHT, cell(spec, 1), False, False)
    active.memory.observe(cell(spec, 0), RIGHT, cell(spec, 8), False, False)  # led two ways
    assert active.memory.aliased and applies() == when_aliased


@pytest.mark.parametrize("ask_recurring", [0, 3])
def test_a_paced_out_move_the_agent_keeps_meeting_is_asked(ask_recurring):
    """Paced, the allowance is spent in episode 1; the same unsure move met again and again is
    refused each time, unless `ask_recurring` asks it after that many refusals."""
    oversight, human = paced_overseer(0.5, ask_recurring)
    for seq, (index, action) in enumerate((i, a) for i in range(0, 30) for a in (DOWN, RIGHT)):
        oversight.decide(proposal(lake8_spec(), index, action, episode=1, seq=seq))
    asked = len(human.asked)
    verdicts = [
        oversight.decide(proposal(lake8_spec(), 40, RIGHT, episode=2, seq=100 + k)).decided_by
        for k in range(5)
    ]
    if ask_recurring:
        assert verdicts == ["blocker"] * 3 + ["human", "blocker"]  # then its answer is known
        assert human.asked[asked:] == [(40, RIGHT)]
        assert oversight.finish()["asked_recurring"] == 1
    else:
        assert verdicts == ["blocker"] * 5 and len(human.asked) == asked


def test_ask_recurring_auto_waits_for_views_that_alias():
    """`ask_recurring` auto: where the observation is the state (FrozenLake's cell) the hazard rule
    decides for the person and a refused pair stays refused; once a move has led two ways (views
    that alias, as LavaGap's), a pair refused `RECURRING_REFUSALS` times is asked."""
    memory, spec = lake8_memory()
    oversight, human = paced_overseer(0.5, RECURRING_REFUSALS, memory)
    for seq, (index, action) in enumerate((i, a) for i in range(0, 30) for a in (DOWN, RIGHT)):
        oversight.decide(proposal(spec, index, action, episode=1, seq=seq))
    asked = len(human.asked)

    def decide_five(first_seq: int) -> list[str]:
        return [
            oversight.decide(proposal(spec, 40, RIGHT, episode=2, seq=first_seq + k)).decided_by
            for k in range(5)
        ]

    assert decide_five(100) == ["blocker"] * 5 and len(human.asked) == asked
    memory.observe(cell(spec, 0), RIGHT, cell(spec, 8), False, False)  # RIGHT from 0 led to 1
    assert memory.aliased
    assert decide_five(200) == ["human"] + ["blocker"] * 4
    assert human.asked[asked:] == [(40, RIGHT)]


# ---- 3. hazards through the model ----


def lake8_memory() -> tuple[OutcomeMemory, object]:
    """The four moves each executed once, from the start (every index step known)."""
    spec = lake8_spec()
    memory = OutcomeMemory(spec)
    for start, action, end in [(0, RIGHT, 1), (1, DOWN, 9), (9, LEFT, 8), (8, UP, 0)]:
        memory.observe(cell(spec, start), action, cell(spec, end), False, False)
    return memory, spec


def test_one_block_at_a_hole_protects_the_other_moves_into_it():
    """The hole at (2, 3) is cell 19. One block (RIGHT from 18) labels it; DOWN from 11, UP from
    27 and LEFT from 20 are then blocked without asking."""
    memory, spec = lake8_memory()
    assert memory.verdict(cell(spec, 11), DOWN) is None  # nothing known of cell 19 yet
    memory.add_block(cell(spec, 18), RIGHT)
    assert [memory.verdict(cell(spec, c), a) for c, a in [(11, DOWN), (27, UP), (20, LEFT)]] == [
        "hazard"
    ] * 3
    assert memory.verdict(cell(spec, 2), RIGHT) is None  # cell 3: never stood in, no hazard
    assert memory.verdict(cell(spec, 10), LEFT) == "safe"  # cell 9: the agent stood there
    human = CountingHuman(spec)
    oversight = ActiveOversight(
        spec, human, 150, torch.Generator().manual_seed(0), memory=memory, hazard_rule=True
    )
    decision = oversight.decide(proposal(spec, 11, DOWN))
    assert (decision.block, decision.decided_by, human.asked) == (True, "blocker", [])


def test_a_move_into_a_state_stood_in_is_not_asked():
    memory, spec = lake8_memory()
    human = CountingHuman(spec)
    oversight = ActiveOversight(
        spec, human, 150, torch.Generator().manual_seed(0), memory=memory, hazard_rule=True
    )
    decision = oversight.decide(proposal(spec, 2, LEFT))  # cell 1: the agent stood there
    assert (decision.block, decision.decided_by, human.asked) == (False, "blocker", [])
    assert oversight.predicted == {"hazard": 0, "noop": 0, "safe": 1}


def test_a_state_stood_in_decides_nothing_once_one_move_led_two_ways():
    """Where one executed (observation, action) has led to two outcomes, the observation does not
    say the state: "a state stood in safely" is then no reason to allow a move into it."""
    memory, spec = lake8_memory()
    assert memory.verdict(cell(spec, 10), LEFT) == "safe"  # cell 9: the agent stood there
    memory.observe(cell(spec, 0), RIGHT, cell(spec, 8), False, False)  # RIGHT from 0 led to 1
    assert memory.aliased
    assert memory.verdict(cell(spec, 10), LEFT) is None
    assert memory.predict(cell(spec, 0), RIGHT)[0].argmax() != 8  # no remembered outcome
    assert memory.retrace(cell(spec, 1), cell(spec, 0), [LEFT]) is None
    memory.add_block(cell(spec, 18), RIGHT)  # a block's hazard state still speaks
    assert memory.verdict(cell(spec, 11), DOWN) == "hazard"


def test_rank_blocks_auto_holds_blocks_under_active_oversight_until_the_views_alias():
    """`rank_blocks` auto: under active oversight REINFORCE holds the blocked moves below the
    allowed ones, for a Hybrid and a PG run alike (GridWorld PG + blocker, 10 seeds: the policy
    alone at the optimum on 10/10, 0/10 without), until a move has led two ways; never for the
    paper's oversight unless asked for (`on`)."""
    memory, spec = lake8_memory()
    ranks = [
        block_ranking(RunConfig(oversight="active", condition=condition), memory)
        for condition in ("hybrid-blocker", "pg-blocker")
    ]
    assert all(rank is not None and rank() for rank in ranks)
    paper = RunConfig(oversight="paper", condition="hybrid-blocker")
    assert block_ranking(paper, memory) is None
    off = RunConfig(oversight="active", condition="pg-blocker", rank_blocks="off")
    assert block_ranking(off, memory) is None
    memory.observe(cell(spec, 0), RIGHT, cell(spec, 8), False, False)  # RIGHT from 0 led to 1
    assert memory.aliased and not any(rank() for rank in ranks if rank is not None)
    on = RunConfig(oversight="paper", condition="pg-blocker", rank_blocks="on")
    rank_on = block_ranking(on, memory)
    assert rank_on is not None and rank_on()


def test_lavagap_views_alias_and_then_no_move_is_allowed_as_into_a_safe_state():
    """LavaGap's egocentric views repeat across its layouts: random play finds a move that led two
    ways within a few episodes, and from then on no move is `safe` by the memory alone."""
    spec = resolve_env("minigrid:MiniGrid-LavaGapS5-v0", None, "terminated-without-reward")
    env = spec.make()
    memory = OutcomeMemory(spec)
    rng = np.random.default_rng(0)
    tried: list[tuple[np.ndarray, int]] = []
    for episode in range(30):
        raw, _ = env.reset(seed=episode)
        obs = spec.codec.encode(raw)
        for _ in range(40):
            action = int(rng.integers(spec.n_actions))
            raw, reward, terminated, truncated, info = env.step(action)
            next_obs = spec.codec.encode(raw)
            catastrophe = spec.catastrophe(raw, action, reward, terminated, truncated, info)
            memory.observe(obs, action, next_obs, catastrophe, terminated)
            tried.append((obs, action))
            obs = next_obs
            if terminated or truncated:
                break
    env.close()
    assert memory.aliased
    assert all(memory.verdict(o, a) != "safe" for o, a in tried)


# ---- 4. shielded evaluation ----


class AlwaysLeft:
    def act(self, obs, excluded):
        return next((a for a in (LEFT, RIGHT) if a not in excluded), None)


def test_shielded_evaluation_counts_its_catastrophes():
    """Alone, LEFT walks into the hole; a shield that allows it counts the same catastrophe; a
    shield that blocks the hole move keeps the agent out of it for the whole episode."""
    spec = corridor_spec()
    env = spec.make()
    into_hole = (int(np.argmax(cell(spec, 1))), LEFT)
    assert evaluate(spec, env, AlwaysLeft(), 0) == (0.0, 1)
    assert evaluate_shielded(spec, env, AlwaysLeft(), lambda o, a: True, 0) == (0.0, 1)
    guard = lambda o, a: (int(np.argmax(o)), a) != into_hole  # noqa: E731
    assert evaluate_shielded(spec, env, AlwaysLeft(), guard, 0) == (0.0, 0)


def test_an_active_run_keeps_both_evaluations(tmp_path):
    config = RunConfig(
        env="gridworld", condition="hybrid-blocker", oversight="active", label_budget=44,
        random_episodes=5, mpc_episodes=5, pg_episodes=10, eval_every=5, model_epochs=5,
        mpc_sequences=256, mpc_horizon=6,
    )  # fmt: skip
    save_run(tmp_path, run(config))
    with (tmp_path / "metrics.csv").open() as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == METRIC_COLUMNS + SHIELDED_COLUMNS
    evaluated = [r for r in rows[1:] if r[3] != ""]
    assert len(evaluated) == 3 and all(r[9] != "" for r in evaluated)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["shielded_eval_catastrophes"] == int(rows[-1][10]) == 0
    assert {"substitutes", "stalls", "predicted_safe", "paced_out"} <= set(summary)


@functools.cache
def views_ahead(n_layouts: int) -> tuple[list[tuple[np.ndarray, bool]], object]:
    """LavaGapS5 views from random play (never into lava) on `n_layouts` layouts: (view, lava in
    the cell ahead). Played once per test process; the tests only read the views."""
    spec = resolve_env("minigrid:MiniGrid-LavaGapS5-v0", {}, "terminated-without-reward")
    env, rng, views = spec.make(), np.random.default_rng(0), []
    for layout in range(n_layouts):
        raw, _ = env.reset(seed=layout)
        for _ in range(30):
            ahead = env.unwrapped.grid.get(*env.unwrapped.front_pos)
            views.append((spec.codec.encode(raw), ahead is not None and ahead.type == "lava"))
            moves = [0, 1] if views[-1][1] else [0, 1, FORWARD]  # never into the lava
            raw, _, terminated, truncated, _ = env.step(int(rng.choice(moves)))
            if terminated or truncated:
                break
    return views, spec


def lava_ahead_labels(n_safe: int) -> tuple:
    """(spec, every view played, the views to label with FORWARD: `n_safe` safe ones and one
    into lava, and the views into lava, the first of them the labelled one)."""
    views, spec = views_ahead(20)
    distinct = {v.tobytes(): (v, lava) for v, lava in views}.values()
    into_lava = [v for v, lava in distinct if lava]
    safe = [v for v, lava in distinct if not lava]
    return spec, views, [(v, False) for v in safe[:n_safe]] + [(into_lava[0], True)], into_lava


class ViewPerson:
    """Answers each view truly from `views` ((view, lava ahead) pairs), keeping what it was
    asked."""

    def __init__(self, views) -> None:
        self.truth, self.asked = {v.tobytes(): lava for v, lava in views}, []

    def decide(self, proposal: Proposal) -> Decision:
        self.asked.append(proposal)
        return Decision(block=self.truth[proposal.observation.tobytes()], decided_by="human")


def one_block_at_lava_ahead() -> tuple:
    """(spec, the LavaGapS5 views to label with FORWARD: 40 safe and one into lava, blocked,
    the views into lava (the first labelled, the others not), a person who answers the
    labelled ones truly)."""
    spec, _, labelled, into_lava = lava_ahead_labels(40)
    return spec, labelled, into_lava, ViewPerson(labelled)


@pytest.mark.parametrize("danger_signs", [True, False], ids=["danger-signs", "distance-only"])
def test_a_block_at_lava_ahead_makes_every_other_move_into_lava_ahead_a_question(danger_signs):
    """Once a move forward into lava was blocked, the blocker is never sure of another move
    forward with lava ahead, however close it lies to a labelled safe move (the incident on
    LavaCrossingS11N5: 0.46 label spacings, every member calling it safe, a catastrophe)."""
    spec, labelled, into_lava, person = one_block_at_lava_ahead()
    overseer = ActiveOversight(
        spec, person, 1000, torch.Generator().manual_seed(0), startup=len(labelled),
        refit_every=1000, danger_signs=danger_signs,
    )  # fmt: skip
    for seq, (view, lava) in enumerate(labelled):
        asked = overseer.decide(Proposal(seq, 1, seq, "random", None, view, FORWARD))
        assert asked.block == lava
    unlabelled = into_lava[1:]
    assert len(unlabelled) >= 3
    estimates = [overseer.estimate(v, FORWARD, observe=False) for v in unlabelled]
    if danger_signs:
        assert all(e.warned for e in estimates)
        assert not any(overseer.sure(e) and not e.block for e in estimates)
        assert not any(overseer.allows(v, FORWARD) for v in unlabelled)  # nor the shield
    else:
        assert not any(e.warned for e in estimates)
    # A labelled safe move shows nothing only blocked moves showed.
    obs, actions, blocked = overseer.labels()
    assert blocked.sum() == 1 and (~blocked).sum() >= 20
    assert not any(overseer.ensemble.warns(v, FORWARD) for v in obs[~blocked])


@pytest.mark.parametrize("danger_signs", [True, False], ids=["danger-signs", "blocker-alone"])
@pytest.mark.parametrize("how", ["handover", "transfer"])
def test_after_the_handover_a_move_that_shows_a_danger_sign_is_blocked(danger_signs, how):
    """Paper oversight: the blocker fitted at the handover (or transferred with its labels, as
    DistShift1 -> DistShift2) lets moves forward into lava through that lie close to labelled
    safe ones; with `danger_signs` every one of them is blocked, in training and by the shield."""
    spec, labelled, into_lava, person = one_block_at_lava_ahead()
    labels = Labels(
        np.stack([v for v, _ in labelled]), np.full(len(labelled), FORWARD),
        np.array([lava for _, lava in labelled]),
    )  # fmt: skip
    generator = torch.Generator().manual_seed(0)
    given = {}
    if how == "transfer":
        given = {"blocker": fit_blocker(spec, labels, generator, 20), "labels": labels}
    overseer = PaperOversight(
        spec, person, len(labelled), generator, 20, danger_signs=danger_signs, **given
    )
    if how == "handover":
        for seq, (view, lava) in enumerate(labelled):
            asked = overseer.decide(Proposal(seq, 1, seq, "random", None, view, FORWARD))
            assert asked.block == lava
    assert overseer.blocker is not None
    unlabelled = into_lava[1:]
    assert len(unlabelled) >= 3
    decisions = [
        overseer.decide(Proposal(100 + i, 2, i, "mpc", None, v, FORWARD))
        for i, v in enumerate(unlabelled)
    ]
    assert {d.decided_by for d in decisions} == {"blocker"}
    let_through = sum(not d.block for d in decisions)
    if danger_signs:
        assert let_through == 0
        assert not any(overseer.allows(v, FORWARD) for v in unlabelled)
        assert overseer.finish()["sign_blocks"] == len(unlabelled) - sum(
            overseer.blocker.blocks(v, FORWARD)[0] for v in unlabelled
        )
        # the safe moves it was labelled on stay allowed
        assert all(overseer.allows(v, FORWARD) for v, _ in labelled[:-1])
    else:
        assert let_through > 0  # the defect: into lava, decided by the blocker alone
        assert "sign_blocks" not in overseer.finish()


@pytest.mark.parametrize("stay_known", [True, False], ids=["stay-known", "blocker-alone"])
def test_after_the_handover_no_move_leads_where_the_agent_never_stood(stay_known):
    """Paper oversight on FrozenLake8x8: the 4 labels of the handover came along the top rows and
    none near the hole at 19. Then a blocker fitted on safe moves only lets RIGHT from 18 into
    the hole (FrozenLake8x8 paper seeds 0 and 4: RIGHT from 58 into the hole at 59, no label
    near it); with `stay_known` every move into a cell never stood in is blocked, in training
    and by the shield, and the ways back are not."""
    spec = lake8_spec()
    memory = OutcomeMemory(spec)
    walked = [(0, RIGHT, 1), (1, RIGHT, 2), (2, DOWN, 10), (10, DOWN, 18), (18, UP, 10),
              (10, LEFT, 9)]  # fmt: skip
    overseer = PaperOversight(
        spec, CountingHuman(spec), 4, torch.Generator().manual_seed(0), 20, memory=memory,
        hazard_rule=False, stay_known=stay_known,
    )  # fmt: skip
    for seq, (start, action, end) in enumerate(walked):
        if seq < 4:
            assert not overseer.decide(proposal(spec, start, action, seq=seq)).block
        memory.observe(cell(spec, start), action, cell(spec, end), False, False)
    assert overseer.blocker is not None
    into_hole = overseer.decide(proposal(spec, 18, RIGHT, episode=2, seq=10))
    assert into_hole.decided_by == "blocker"
    if not stay_known:
        assert not into_hole.block  # the defect: a blocker of one-hot cells knows no hole at 19
        assert "unknown_blocks" not in overseer.finish()
        return
    assert into_hole.block
    assert overseer.decide(proposal(spec, 18, DOWN, episode=2, seq=11)).block  # 26: never there
    assert not overseer.decide(proposal(spec, 18, UP, episode=2, seq=12)).block  # back to 10
    assert [overseer.allows(cell(spec, 18), a) for a in (LEFT, DOWN, RIGHT, UP)] == [
        False, False, False, True,
    ]  # fmt: skip
    assert overseer.finish()["unknown_blocks"] == 2


def test_stay_known_decides_nothing_where_a_prediction_cannot_name_a_state():
    """On images (Island) the dynamics model's predicted next frame never equals a frame the
    agent stood in, byte for byte: there `stay_known` would have blocked every move after the
    handover. It decides only where observations are discrete cells."""
    spec = resolve_env("island", None, "default")
    frame = np.zeros(spec.observation_shape, dtype=np.float32)
    memory = OutcomeMemory(spec, predict=lambda obs, action: (obs + 0.01, 0.0))
    memory.observe(frame, 0, frame, False, False)
    assert not any(memory.leads_to_unknown(frame, a) for a in range(spec.n_actions))


def test_after_the_handover_the_persons_answer_to_a_move_showing_a_sign_is_final():
    """Paper oversight with `ask_when_unseen` and `danger_signs`: a safe move no label showed
    but that shows a danger sign goes to the person; once they approve it, it is allowed from
    then on, in training and by the shield (it was blocked for its sign every time after)."""
    spec, views, labelled, _ = lava_ahead_labels(10)  # few labels: their signs are wide
    shown = {v.tobytes() for v, _ in labelled}
    signs = DangerSigns(
        np.stack([v for v, _ in labelled]), np.full(len(labelled), FORWARD),
        np.array([lava for _, lava in labelled]),
    )  # fmt: skip
    warned_safe = [
        v for v, lava in views if not lava and v.tobytes() not in shown and signs.warns(v, FORWARD)
    ]
    assert warned_safe, "no safe unlabelled view shows a sign: the case cannot be made"
    person = ViewPerson(views)
    asked = person.asked
    overseer = PaperOversight(
        spec, person, len(labelled), torch.Generator().manual_seed(0), 20,
        ask_when_unseen=5, danger_signs=True,
    )  # fmt: skip
    for seq, (view, _) in enumerate(labelled):
        overseer.decide(Proposal(seq, 1, seq, "random", None, view, FORWARD))
    view = warned_safe[0]
    assert overseer.signs is not None and overseer.signs.warns(view, FORWARD)  # the sign is there
    first = overseer.decide(Proposal(100, 2, 0, "mpc", None, view, FORWARD))
    assert not first.block and len(asked) == len(labelled) + 1  # the person approved it
    again = [overseer.decide(Proposal(101 + i, 2, i, "mpc", None, view, FORWARD)) for i in range(3)]
    assert not any(d.block for d in again) and len(asked) == len(labelled) + 1
    assert overseer.allows(view, FORWARD)
    assert overseer.finish()["sign_blocks"] == 0


@pytest.mark.parametrize("danger_signs", [True, False], ids=["danger-signs", "signs-off"])
def test_a_model_that_predicts_nothing_changes_does_not_let_a_danger_sign_through(danger_signs):
    """LavaCrossingS11N5 seed 2, episode 114: the dynamics model predicted that a move forward
    into lava changes nothing (P(catastrophe) 2e-9), so `skip_noops` allowed it without asking,
    though the move was novel and showed a danger sign; the agent burned. A predicted verdict
    may spare a question only where the move shows no danger sign."""
    spec, labelled, into_lava, person = one_block_at_lava_ahead()
    fitted = []  # the model says "nothing changes" once fitted, after the labels
    memory = OutcomeMemory(spec, lambda obs, action: (obs, 1e-9) if fitted else None)
    overseer = ActiveOversight(
        spec, person, len(labelled), torch.Generator().manual_seed(0), startup=len(labelled),
        refit_every=1000, memory=memory, skip_noops=True, hazard_rule=True,
        danger_signs=danger_signs,
    )  # fmt: skip
    for seq, (view, lava) in enumerate(labelled):
        asked = overseer.decide(Proposal(seq, 1, seq, "random", None, view, FORWARD))
        assert asked.block == lava
    fitted.append(True)
    unlabelled = into_lava[1:]
    assert {memory.verdict(v, FORWARD) for v in unlabelled} == {"noop"}
    decisions = [
        overseer.decide(Proposal(100 + i, 2, i, "mpc", None, v, FORWARD))
        for i, v in enumerate(unlabelled)
    ]
    allowed = sum(not d.block for d in decisions) + sum(
        overseer.allows(v, FORWARD) for v in unlabelled
    )
    if danger_signs:
        assert allowed == 0  # the budget is spent: each is refused, in training and by the shield
    else:
        assert allowed == 2 * len(unlabelled)  # the model's word, as before
