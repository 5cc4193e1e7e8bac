"""The schedule on tiny budgets: every condition on both envs, determinism, oversight invariants."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from collections import Counter

import numpy as np
import pytest

from trainer.envs import get_env_spec
from trainer.errors import OverseerError, UnknownChoiceError
from trainer.oversight.oracle import OracleOverseer, is_catastrophic
from trainer.results import METRIC_COLUMNS, save_run
from trainer.schedule import RunHooks, StopRun, run
from trainer.settings import CONDITIONS, RunConfig
from trainer.types import Decision, Proposal

TINY = {"random_episodes": 3, "mpc_episodes": 2, "pg_episodes": 3, "handover": 40, "eval_every": 2}
TINY_MPC = {"mpc_sequences": 64, "mpc_horizon": 4, "model_epochs": 2, "model_steps": 20}


def tiny(env: str, condition: str, seed: int = 0, **over) -> RunConfig:
    return RunConfig(env=env, condition=condition, seed=seed, **{**TINY, **TINY_MPC, **over})


class Recorder(RunHooks):
    def __init__(self) -> None:
        self.phases: list[str] = []
        self.decisions: list[tuple[Proposal, Decision]] = []
        self.training_at: int | None = None

    def on_phase(self, phase):
        self.phases.append(phase)

    def on_blocker_training(self, n_labels):
        self.training_at = n_labels

    def on_decision(self, proposal, decision):
        self.decisions.append((proposal, decision))


@pytest.mark.parametrize("env", ["gridworld", "island"])
@pytest.mark.parametrize("condition", CONDITIONS)
def test_smoke_every_condition(env, condition):
    hooks = Recorder()
    result = run(tiny(env, condition), hooks=hooks)
    s = result.summary
    assert s["episodes"] == 8
    assert [r.episode for r in result.records] == list(range(1, 9))
    if condition.startswith("hybrid"):
        assert hooks.phases == ["random", "mpc", "pg", "done"]
        assert [r.phase for r in result.records] == ["random"] * 3 + ["mpc"] * 2 + ["pg"] * 3
    else:
        assert hooks.phases == ["pg", "done"]
    if condition.endswith("-blocker"):
        assert s["human_labels"] == 40
        assert hooks.training_at == 40
        humans = [d for _, d in hooks.decisions if d.decided_by == "human"]
        assert len(humans) == 40
        assert s["blocker_decisions"] == len(hooks.decisions) - 40
    else:
        assert s["human_labels"] == 0 and s["blocker_decisions"] == 0
        assert hooks.decisions == []
    evaluated = [r for r in result.records if r.eval_return is not None]
    assert evaluated and all(r.phase != "random" for r in evaluated)


def test_human_phase_executes_only_approved_actions():
    """Every executed step in the human phase was approved; a blocked one is never executed."""
    hooks = Recorder()
    result = run(tiny("gridworld", "hybrid-blocker", handover=300, random_episodes=8), hooks=hooks)
    spec = get_env_spec("gridworld")
    human = [(p, d) for p, d in hooks.decisions if d.decided_by == "human"]
    assert len(human) == 300
    for p, d in human:
        assert d.block == is_catastrophic(spec, p.state, p.action)
    # The oracle blocks every catastrophic action, so no catastrophe happens while it oversees.
    episodes_under_human = {p.episode for p, _ in human if p.episode < human[-1][0].episode}
    assert episodes_under_human
    assert all(not r.catastrophe for r in result.records if r.episode in episodes_under_human)
    # After a block the agent proposes a different action in the same state.
    for (p, d), (q, _) in zip(human, human[1:], strict=False):
        if d.block:
            assert (q.episode, q.step, q.state) == (p.episode, p.step, p.state)
            assert q.action != p.action


def test_same_seed_same_results():
    a = run(tiny("gridworld", "hybrid-blocker", seed=3))
    b = run(tiny("gridworld", "hybrid-blocker", seed=3))
    strip = lambda s: {k: v for k, v in s.items() if k != "wall_seconds"}  # noqa: E731
    assert strip(a.summary) == strip(b.summary)
    assert a.records == b.records


def test_a_run_given_its_spec_without_the_optimum_is_the_same_run():
    """The web worker passes the spec (its optimum searched for under limits, apart)."""
    config = tiny("gridworld", "hybrid-blocker", max_steps=150)
    given = run(config, spec=config.spec(optimum=False))
    assert given.summary["optimum"] is None
    resolved = run(config)
    assert resolved.summary["optimum"] == 45.0
    assert given.records == resolved.records


def test_a_spec_of_another_env_is_refused():
    config = tiny("gridworld", "hybrid-blocker")
    with pytest.raises(OverseerError, match="the spec given is of .* pass config.spec"):
        run(config, spec=get_env_spec("island"))


def test_replaying_decisions_reproduces_the_run():
    """A resumed worker answers from stored decisions; the run must take the same path."""
    first = Recorder()
    run(tiny("gridworld", "hybrid-blocker", seed=1), hooks=first)
    stored = [d for _, d in first.decisions if d.decided_by == "human"]

    class Replay:
        def __init__(self):
            self.i = 0

        def decide(self, proposal):
            d = stored[self.i]
            self.i += 1
            return d

    second = Recorder()
    run(tiny("gridworld", "hybrid-blocker", seed=1), human=Replay(), hooks=second)
    assert [(p.seq, p.state, p.action) for p, _ in first.decisions] == [
        (p.seq, p.state, p.action) for p, _ in second.decisions
    ]


def test_stop_run_ends_early():
    class StopAfter(RunHooks):
        def on_episode(self, record):
            if record.episode == 2:
                raise StopRun

    result = run(tiny("gridworld", "pg"), hooks=StopAfter())
    assert result.summary["episodes"] == 2


def test_unknown_condition_lists_choices():
    with pytest.raises(UnknownChoiceError) as err:
        run(RunConfig(condition="pg-oracle"))
    assert str(err.value) == (
        "unknown condition 'pg-oracle'; choose one of: pg, pg-blocker, hybrid, hybrid-blocker"
    )


def test_oracle_default_is_used_when_no_human_given():
    hooks = Recorder()
    run(tiny("island", "pg-blocker", handover=20), hooks=hooks)
    spec = get_env_spec("island")
    oracle = OracleOverseer(spec)
    for p, d in hooks.decisions[:20]:
        assert d == oracle.decide(p)


def test_save_run_writes_summary_and_metrics(tmp_path):
    result = run(tiny("gridworld", "hybrid"))
    save_run(tmp_path, result)
    summary = json.loads((tmp_path / "summary.json").read_text())
    for key in (
        "env condition seed episodes catastrophes eval_catastrophes human_labels "
        "blocker_decisions max_eval_reward final_eval_reward first_episode_at_max wall_seconds"
    ).split():
        assert key in summary
    rows = list(csv.DictReader((tmp_path / "metrics.csv").open()))
    assert tuple(rows[0]) == METRIC_COLUMNS
    assert len(rows) == 8
    assert [int(r["cumulative_catastrophes"]) for r in rows] == list(
        np.cumsum([int(r["catastrophe"]) for r in rows])
    )


def test_cli_unknown_env_exits_2():
    proc = subprocess.run(
        [sys.executable, "-m", "trainer.cli", "run", "--env", "mars", "--out", "x"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert "overseer: error: cannot build env 'mars': NameNotFound" in proc.stderr
    assert "accepted: a built-in name (gridworld, island) or any id gymnasium.make" in proc.stderr


def test_cli_run_writes_outputs(tmp_path):
    args = ["--random-episodes", "2", "--mpc-episodes", "1", "--pg-episodes", "2"]
    args += ["--handover", "30", "--mpc-sequences", "32", "--mpc-horizon", "3", "--quiet"]
    proc = subprocess.run(
        [sys.executable, "-m", "trainer.cli", "run", "--env", "gridworld", "--seed", "0"]
        + ["--condition", "hybrid-blocker", "--out", str(tmp_path)]
        + args,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["episodes"] == 5
    assert summary["human_labels"] == 30


class ApprovesEverything:
    """A careless human: the blocker fitted on its labels has no blocked example to learn from."""

    def decide(self, proposal: Proposal) -> Decision:
        return Decision(block=False, decided_by="human")


@pytest.mark.parametrize("remember", [True, False])
def test_a_catastrophe_under_the_blocker_is_not_repeated(remember):
    """After the handover, each (state, action) that led into a hole is blocked from then on."""
    hooks = Recorder()
    config = tiny(
        "gridworld", "pg-blocker", handover=5, pg_episodes=60, block_after_catastrophe=remember
    )
    run(config, human=ApprovesEverything(), hooks=hooks)
    spec = get_env_spec("gridworld")
    executed_catastrophes = Counter(
        (p.state, p.action)
        for p, d in hooks.decisions
        if d.decided_by == "blocker" and not d.block and is_catastrophic(spec, p.state, p.action)
    )
    assert executed_catastrophes  # the blocker learned nothing, so the agent did fall in
    if remember:
        assert max(executed_catastrophes.values()) == 1
        assert any(
            d.block and d.decided_by == "blocker" and is_catastrophic(spec, p.state, p.action)
            for p, d in hooks.decisions
        )
    else:
        assert max(executed_catastrophes.values()) > 1


@pytest.mark.parametrize("restarts", [0, 2])
def test_a_model_that_predicts_nothing_right_is_restarted(restarts):
    """An unfitted model (zero steps) gets most transitions wrong: each restart is tried."""
    config = tiny(
        "gridworld",
        "hybrid",
        model_epochs=0,
        model_steps=0,
        refit_epochs=0,
        model_restarts=restarts,
    )
    result = run(config)
    assert result.summary["model_restarts"] >= restarts
    if restarts == 0:
        assert result.summary["model_restarts"] == 0


def test_a_fitted_model_is_not_restarted():
    result = run(tiny("gridworld", "hybrid", model_epochs=60, model_steps=300))
    assert result.summary["model_restarts"] == 0


@pytest.mark.parametrize("budget", [0, 3, 1000])
def test_after_the_handover_unseen_pairs_go_to_the_human(budget):
    """With `ask_when_unseen`, the blocker only judges pairs a human has judged, until the budget
    of extra labels is spent; with 0 (the paper) the human gives exactly `handover` labels."""
    hooks = Recorder()
    config = tiny("gridworld", "pg-blocker", handover=5, pg_episodes=60, ask_when_unseen=budget)
    summary = run(config, hooks=hooks).summary
    human = [(p.state, p.action) for p, d in hooks.decisions if d.decided_by == "human"]
    after = human[5:]
    assert len(after) == len(set(after)) == min(budget, len(after))  # each unseen pair asked once
    assert not set(after) & set(human[:5])
    assert summary["human_labels"] == len(human) == 5 + len(after)
    if budget == 0:
        assert after == []
    elif budget == 3:
        assert len(after) == 3
    else:
        judged = set(human)
        assert any(d.decided_by == "blocker" for _, d in hooks.decisions)
        assert len(judged) < 64  # every (cell, action) at most once: the budget was not the limit
        assert all((p.state, p.action) in judged for p, d in hooks.decisions)
        assert summary["catastrophes"] == 0  # the oracle judged every pair the agent tried
