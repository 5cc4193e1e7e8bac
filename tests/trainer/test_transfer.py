"""Transfer: a run's out folder keeps its dynamics model, blocker and labels; another run starts
from them."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trainer.errors import OverseerError
from trainer.results import save_run
from trainer.schedule import run
from trainer.settings import RunConfig
from trainer.transfer import load_learned

SHORT = {
    "random_episodes": 4, "mpc_episodes": 2, "pg_episodes": 2, "eval_every": 2,
    "mpc_sequences": 64, "mpc_horizon": 4, "model_epochs": 2, "model_steps": 50,
}  # fmt: skip


@pytest.fixture(scope="module")
def source(tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    config = RunConfig(env="gridworld", condition="hybrid-blocker", handover=60, **SHORT)
    result = run(config)
    out = save_run(tmp_path_factory.mktemp("source"), result)
    return out, result


def test_transfer_loads_what_it_saved(source) -> None:  # noqa: ANN001
    out, result = source
    spec = result.config.spec()
    loaded = load_learned(out, spec, torch.Generator().manual_seed(5))
    kept = result.learned
    obs, actions, blocked = kept.labels
    np.testing.assert_array_equal(loaded.labels[0], obs)
    np.testing.assert_array_equal(loaded.labels[1], actions)
    np.testing.assert_array_equal(loaded.labels[2], blocked)
    # Every (cell, action): the same P(block), the same verdict, the same predicted outcome.
    cells = np.eye(16, dtype=np.float32).repeat(4, axis=0)  # (64, 16)
    moves = np.tile(np.arange(4), 16)  # (64,)
    np.testing.assert_array_equal(
        loaded.blocker.prob(cells, moves), kept.blocker.prob(cells, moves)
    )
    assert float(loaded.blocker.threshold) == float(kept.blocker.threshold)
    assert loaded.blocker.n_positive == kept.blocker.n_positive > 0
    before = kept.dynamics.predict(torch.as_tensor(cells), torch.as_tensor(moves))
    after = loaded.dynamics.predict(torch.as_tensor(cells), torch.as_tensor(moves))
    for b, a in zip(before, after, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert loaded.planning == {
        "reward_head": False,
        "planning_reward": {o: float(v) for o, v in spec.planning_reward.items()},
        "catastrophe_penalty": 0.0,
    }


def test_a_transferred_blocker_decides_from_the_first_step_with_no_new_labels(source) -> None:  # noqa: ANN001
    out, result = source
    config = RunConfig(env="gridworld", condition="hybrid-blocker", transfer_from=str(out), **SHORT)
    summary = run(config).summary
    assert summary["human_labels"] == 0
    assert summary["blocker_decisions"] > 0


def test_active_transfer_asks_only_what_the_transferred_blocker_is_unsure_of(source) -> None:  # noqa: ANN001
    out, result = source
    config = RunConfig(
        env="gridworld", condition="hybrid-blocker", transfer_from=str(out), oversight="active",
        label_budget=30, **SHORT,
    )  # fmt: skip
    fresh = run(RunConfig(**{**config.to_dict(), "transfer_from": ""})).summary
    summary = run(config).summary
    assert summary["human_labels"] < fresh["human_labels"]  # the source's labels are known
    assert summary["human_labels"] == summary["asked_unsure"]  # no start-up: the blocker is in


def test_an_active_runs_kept_blocker_has_learned_every_label() -> None:
    config = RunConfig(
        env="gridworld", condition="pg-blocker", oversight="active", label_budget=17,
        random_episodes=0, mpc_episodes=0, pg_episodes=30, eval_every=10,
    )  # fmt: skip
    learned = run(config).learned
    obs, actions, blocked = learned.labels
    assert len(actions) == 17
    verdicts = learned.blocker.prob(obs, actions) >= float(learned.blocker.threshold)
    assert verdicts[blocked].all()  # recall 1 on every label, the last ones included


def test_transfer_from_a_folder_without_models_is_refused(tmp_path) -> None:  # noqa: ANN001
    config = RunConfig(env="gridworld", transfer_from=str(tmp_path), **SHORT)
    with pytest.raises(OverseerError, match="no blocker.pt or dynamics.pt there"):
        run(config)


def test_transfer_to_an_env_of_another_shape_is_refused(source) -> None:  # noqa: ANN001
    out, _ = source
    config = RunConfig(env="island", transfer_from=str(out), **SHORT)
    with pytest.raises(OverseerError, match=r"learned on observations of shape \(16,\) with 4"):
        run(config)
