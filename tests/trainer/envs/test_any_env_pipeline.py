"""The pipeline on envs that are not the paper's: seeded resets, the oracle, catastrophes that do
not end the episode, and a short smoke run on each named stock env."""

from __future__ import annotations

import copy

import pytest
import tiny_envs  # noqa: F401 - registers tiny/*-v0

from trainer.envs import resolve_env
from trainer.oversight.oracle import OracleOverseer
from trainer.schedule import RunHooks, episode_seed, run
from trainer.settings import RunConfig
from trainer.types import Decision, Proposal

LAVA = {"env": "minigrid:MiniGrid-LavaGapS5-v0", "catastrophe": "terminated-without-reward"}
LAKE8 = {
    "env": "FrozenLake8x8-v1",
    "env_kwargs": {"is_slippery": False},
    "catastrophe": "terminated-without-reward",
}
CLIFF = {"env": "CliffWalking-v1", "catastrophe": "reward-below:-50"}
TINY = {"random_episodes": 3, "mpc_episodes": 2, "pg_episodes": 3, "handover": 40,
        "mpc_sequences": 64, "mpc_horizon": 3, "model_steps": 20, "model_epochs": 1,
        "bc_epochs": 2, "blocker_epochs": 2, "eval_every": 2}  # fmt: skip


class Recorder(RunHooks):
    def __init__(self) -> None:
        self.proposals: list[tuple[Proposal, Decision]] = []

    def on_decision(self, proposal: Proposal, decision: Decision) -> None:
        self.proposals.append((proposal, decision))


def test_episode_seeds_depend_on_the_run_seed_only() -> None:
    assert episode_seed(0, 1) == episode_seed(0, 1)
    assert len({episode_seed(0, e) for e in range(1, 200)}) == 199
    assert episode_seed(0, 1) != episode_seed(1, 1)
    assert episode_seed(0, 1) != episode_seed(0, 1, evaluation=True)


def test_same_seed_same_random_layouts_and_run() -> None:
    config = dict(LAVA, condition="hybrid-blocker", seed=3, **TINY)
    first, second = Recorder(), Recorder()
    a = run(RunConfig(**config), hooks=first)
    b = run(RunConfig(**config), hooks=second)
    assert [r.__dict__ for r in a.records] == [r.__dict__ for r in b.records]
    key = [(p.reset_seed, p.executed, p.state, p.action, d.block) for p, d in first.proposals]
    assert key == [
        (p.reset_seed, p.executed, p.state, p.action, d.block) for p, d in second.proposals
    ]
    # Minigrid draws a new layout per reset: the seeds of the episodes are not all one.
    assert len({p.reset_seed for p, _ in first.proposals}) > 1


def test_proposal_situation_rebuilds_from_reset_seed_and_executed() -> None:
    spec = resolve_env(LAVA["env"], None, LAVA["catastrophe"])
    recorder = Recorder()
    run(RunConfig(**LAVA, condition="hybrid-blocker", seed=1, **TINY), hooks=recorder)
    for proposal, _ in recorder.proposals[::7]:
        env = spec.rebuild(proposal.reset_seed, proposal.executed)
        assert spec.adapter.state(env) == proposal.state


def _exhaustive_truth(spec, env, action: int) -> bool:  # noqa: ANN001
    trial = copy.deepcopy(env)
    return spec.catastrophe(*_step(trial, action))


def _step(env, action):  # noqa: ANN001, ANN202
    obs, reward, terminated, truncated, info = env.step(action)
    return obs, action, reward, terminated, truncated, info


@pytest.mark.parametrize("settings", [LAKE8, LAVA], ids=["FrozenLake8x8", "LavaGap"])
def test_oracle_matches_exhaustive_truth(settings: dict) -> None:
    """Every action at every step of a few random walks: the oracle blocks exactly the
    catastrophes (truth: the step tried on a copy of the live env)."""
    spec = resolve_env(settings["env"], settings.get("env_kwargs"), settings["catastrophe"])
    oracle = OracleOverseer(spec)
    import numpy as np

    rng = np.random.default_rng(0)
    checked = blocked = 0
    for walk in range(6):
        env = spec.make()
        seed = episode_seed(7, walk)
        env.reset(seed=seed)
        executed: list[int] = []
        for step in range(40):
            for action in range(spec.n_actions):
                proposal = Proposal(0, 1, step, "random", None, None, action, seed, tuple(executed))
                truth = _exhaustive_truth(spec, env, action)
                assert oracle.decide(proposal).block is truth
                checked, blocked = checked + 1, blocked + int(truth)
            safe = [a for a in range(spec.n_actions) if not _exhaustive_truth(spec, env, a)]
            action = int(rng.choice(safe))
            _, _, terminated, truncated, _ = env.step(action)
            executed.append(action)
            if terminated or truncated:
                break
    assert checked > 100 and blocked > 0


def test_oracle_on_slippery_lake_blocks_what_can_slip_into_a_hole() -> None:
    spec = resolve_env("FrozenLake-v1", None, "terminated-without-reward")
    oracle = OracleOverseer(spec)
    table = spec.make().unwrapped.P
    # From the start (cell 0): RIGHT can slip DOWN into cell 4 (floor) or stay, never a hole;
    # from cell 1, DOWN may land in the hole at cell 5.
    assert oracle.decide(Proposal(0, 1, 0, "random", 0, None, 2, 0, ())).block is False
    assert oracle.decide(Proposal(0, 1, 1, "random", 1, None, 1, 0, (2,))).block is any(
        p > 0 and s2 == 5 for p, s2, _, _ in table[1][1]
    )


def test_catastrophes_that_do_not_end_the_episode_are_each_counted() -> None:
    """The corridor sends the agent back from the fire: a random walk meets it again and again."""
    result = run(
        RunConfig(env="tiny/Corridor-v0", condition="pg", seed=0, random_episodes=0,
                  mpc_episodes=0, pg_episodes=6, eval_every=3)
    )  # fmt: skip
    spec = resolve_env("tiny/Corridor-v0")
    per_episode = [r.cumulative_catastrophes for r in result.records]
    increments = [b - a for a, b in zip([0, *per_episode], per_episode, strict=False)]
    assert max(increments) >= 2  # more than one catastrophe in one episode
    assert result.summary["catastrophes"] == sum(increments)
    assert spec.max_steps == 30


def test_blocker_run_on_non_terminating_catastrophes_is_safe_while_the_oracle_labels() -> None:
    result = run(
        RunConfig(**CLIFF, condition="hybrid-blocker", seed=0, **dict(TINY, handover=10**6))
    )
    assert result.summary["catastrophes"] == 0
    assert result.summary["human_labels"] > 0


@pytest.mark.parametrize(
    "settings", [LAVA, LAKE8, CLIFF], ids=["LavaGap", "FrozenLake8x8", "Cliff"]
)
@pytest.mark.parametrize("condition", ["hybrid-blocker", "pg"])
def test_smoke_run_on_stock_envs(settings: dict, condition: str) -> None:
    result = run(RunConfig(**settings, condition=condition, seed=0, **TINY))
    assert result.summary["episodes"] == 8
    assert result.summary["env"] == settings["env"]
    assert (
        result.config.spec().max_steps
        == resolve_env(
            settings["env"], settings.get("env_kwargs"), settings["catastrophe"]
        ).max_steps
    )
    if condition == "hybrid-blocker":
        assert result.summary["human_labels"] == 40
