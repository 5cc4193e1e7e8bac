"""Any Gymnasium env into an EnvSpec: observation codecs, catastrophe rules, refusals."""

from __future__ import annotations

import numpy as np
import pytest
import tiny_envs  # noqa: F401 - registers tiny/*-v0
from gymnasium import spaces

from trainer.envs import resolve_env
from trainer.envs.catastrophe import parse_rule
from trainer.envs.spaces import make_codec
from trainer.errors import EnvRefusedError
from trainer.oversight.oracle import OracleOverseer
from trainer.types import Proposal

FORWARD = 2
"""Minigrid's move forward."""

# --- observation spaces ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kind", "shape", "family", "kinds"),
    [
        ("discrete", (5,), "mlp", ["onehot"]),
        ("multidiscrete", (7,), "mlp", ["onehot", "onehot"]),
        ("box", (2,), "mlp", ["real"]),
        ("image", (3, 6, 10), "cnn", []),
        ("dict", (6,), "mlp", ["onehot", "real"]),
        ("tuple", (8,), "mlp", ["onehot", "real"]),
    ],
)
def test_codec_per_space_kind(kind: str, shape: tuple, family: str, kinds: list) -> None:
    spec = resolve_env("tiny/Corridor-v0", {"observation": kind})
    assert spec.observation_shape == shape
    assert spec.model_family == family
    assert [s.kind for s in spec.codec.segments] == kinds
    env = spec.make()
    obs, _ = env.reset(seed=0)
    encoded = spec.codec.encode(obs)
    assert encoded.dtype == np.float32 and encoded.shape == shape
    assert 0.0 <= encoded.min() and encoded.max() <= 1.0


def test_codec_values() -> None:
    assert make_codec(spaces.Discrete(4, start=1)).encode(2).tolist() == [0, 1, 0, 0]
    multi = make_codec(spaces.MultiDiscrete([3, 2]))
    assert multi.encode(np.array([2, 1])).tolist() == [0, 0, 1, 0, 1]
    box = make_codec(spaces.Box(-1.0, 3.0, (2,)))
    assert box.encode(np.array([-1.0, 1.0])).tolist() == [0.0, 0.5]
    unbounded = make_codec(spaces.Box(-np.inf, np.inf, (1,)))
    assert unbounded.encode(np.array([7.5])).tolist() == [7.5]
    image = make_codec(spaces.Box(0, 255, (2, 2, 3), np.uint8))
    frame = np.zeros((2, 2, 3), np.uint8)
    frame[0, 1, 2] = 255
    assert image.encode(frame)[2, 0, 1] == 1.0 and image.encode(frame).sum() == 1.0


def test_text_only_observation_is_refused() -> None:
    with pytest.raises(EnvRefusedError, match=r"has no numeric part; accepted: Discrete"):
        resolve_env("tiny/Corridor-v0", {"observation": "text"})


# --- refusals --------------------------------------------------------------------------------


def test_unbuildable_env_is_refused_with_what_is_accepted() -> None:
    with pytest.raises(EnvRefusedError) as info:
        resolve_env("NoSuchWorld-v0")
    message = str(info.value)
    assert message.startswith("cannot build env 'NoSuchWorld-v0': NameNotFound")
    assert (
        "accepted: a built-in name (gridworld, island) or any id gymnasium.make accepts" in message
    )


def test_continuous_actions_are_refused() -> None:
    with pytest.raises(
        EnvRefusedError,
        match=r"has action space Box\(-1.0, 1.0, \(1,\), float32\); Overseer "
        r"needs a discrete one",
    ):
        resolve_env("tiny/Steering-v0")


def test_env_without_catastrophe_signal_is_refused() -> None:
    with pytest.raises(EnvRefusedError) as info:
        resolve_env("tiny/Silent-v0")
    assert str(info.value).startswith(
        "env 'tiny/Silent-v0' gives no catastrophe signal: in 300 random steps its info had "
        "neither 'catastrophe' nor 'cost' (keys seen: none); pass a catastrophe rule, one of:"
    )
    # ... and accepted once a rule that needs no info key is given.
    assert (
        resolve_env("tiny/Silent-v0", None, "reward-below:-5").catastrophe.name == "reward-below:-5"
    )


def test_builtin_takes_no_env_kwargs() -> None:
    with pytest.raises(EnvRefusedError, match="the built-in env 'gridworld' takes no env_kwargs"):
        resolve_env("gridworld", {"map_name": "8x8"})


# --- catastrophe rules -----------------------------------------------------------------------


def test_default_rule_reads_catastrophe_then_cost() -> None:
    rule = parse_rule(None)
    assert rule(None, 0, 0.0, False, False, {"catastrophe": True}) is True
    assert rule(None, 0, 0.0, False, False, {"catastrophe": False, "cost": 1}) is False
    assert rule(None, 0, 0.0, False, False, {"cost": 0.5}) is True
    assert rule(None, 0, 0.0, False, False, {"cost": 0}) is False


def test_terminated_without_reward() -> None:
    rule = parse_rule("terminated-without-reward")
    assert rule(None, 0, 0.0, True, False, {}) is True
    assert rule(None, 0, 1.0, True, False, {}) is False  # the goal
    assert rule(None, 0, 0.0, False, True, {}) is False  # the time limit
    assert rule(None, 0, 0.0, False, False, {}) is False
    assert rule(None, 0, 0.0, True, True, {}) is True  # a hole or lava on the last step


def test_a_step_into_lava_on_the_last_step_is_a_catastrophe_and_the_oracle_blocks_it() -> None:
    """Minigrid ends a step into lava with `terminated` and, on the episode's last step, with
    `truncated` too: the rule called that step safe, so the oracle approved it and a run did not
    count it (LavaGapS5, paper oversight, seed 4: one such label taught the blocker that a move
    forward with lava ahead can be safe, and a later one burned)."""
    spec = resolve_env("minigrid:MiniGrid-LavaGapS5-v0", {}, "terminated-without-reward")
    seed = next(s for s in range(50) if _lava_ahead(spec.rebuild(s, [])))
    env = spec.rebuild(seed, [])
    waits = [6] * (env.unwrapped.max_steps - 1)  # `done` changes nothing in LavaGap
    env = spec.rebuild(seed, waits)
    assert _lava_ahead(env)
    _, reward, terminated, truncated, info = env.step(FORWARD)
    assert (terminated, truncated, reward) == (True, True, 0)
    assert spec.catastrophe(None, FORWARD, reward, terminated, truncated, info)
    into_lava = Proposal(
        0, 0, len(waits), "random", None, np.zeros(0), FORWARD, reset_seed=seed,
        executed=tuple(waits),
    )  # fmt: skip
    assert OracleOverseer(spec).decide(into_lava).block


def _lava_ahead(env) -> bool:  # noqa: ANN001 - a Minigrid env
    ahead = env.unwrapped.grid.get(*env.unwrapped.front_pos)
    return ahead is not None and ahead.type == "lava"


def test_reward_below_info_and_function_rules() -> None:
    assert parse_rule("reward-below:-50")(None, 0, -100.0, False, False, {}) is True
    assert parse_rule("reward-below:-50")(None, 0, -50.0, False, False, {}) is False
    assert parse_rule("info:crashed")(None, 0, 0.0, False, False, {"crashed": 1}) is True
    assert parse_rule("info:crashed")(None, 0, 0.0, False, False, {}) is False
    assert parse_rule("tiny_envs:crashed")(None, 0, -10.0, False, False, {}) is True


@pytest.mark.parametrize(
    ("rule", "message"),
    [
        ("sometimes", "unknown catastrophe rule 'sometimes'; accepted: default"),
        ("reward-below:low", "'low' is not a number; write reward-below:-50"),
        ("info:", "catastrophe rule 'info:' needs a key"),
        ("tiny_envs:nothing", "cannot load nothing from tiny_envs"),
    ],
)
def test_bad_rules_are_refused(rule: str, message: str) -> None:
    with pytest.raises(EnvRefusedError, match=message):
        parse_rule(rule)


# --- what the spec knows ---------------------------------------------------------------------


def test_max_steps_default_registered_and_given() -> None:
    assert resolve_env("tiny/Corridor-v0").max_steps == 30
    assert resolve_env("CliffWalking-v1", None, "reward-below:-50").max_steps == 500
    assert resolve_env("tiny/Corridor-v0", None, None, 7).max_steps == 7
    with pytest.raises(EnvRefusedError, match="max_steps must be >= 1, got 0"):
        resolve_env("tiny/Corridor-v0", None, None, 0)


def test_stock_grid_adapters() -> None:
    lake = resolve_env("FrozenLake8x8-v1", {"is_slippery": False}, "terminated-without-reward")
    assert lake.action_names == ("LEFT", "DOWN", "RIGHT", "UP")
    assert lake.deterministic is True and lake.optimum == 1.0
    assert resolve_env("FrozenLake-v1", None, "terminated-without-reward").deterministic is False
    lava = resolve_env("minigrid:MiniGrid-LavaGapS5-v0", None, "terminated-without-reward")
    assert lava.action_names[:3] == ("left", "right", "forward")
    env = lava.make()
    env.reset(seed=3)
    x, y, direction = lava.adapter.state(env)
    assert lava.adapter.agent_cell(env) == (y, x)
    assert lava.adapter.move(env, 2, "forward") == [(0, 1), (1, 0), (0, -1), (-1, 0)][direction]
    assert lava.adapter.move(env, 0, "left") is None
    assert lava.optimum is None  # random layouts
    cliff = resolve_env("CliffWalking-v1", None, "reward-below:-50")
    assert cliff.optimum == -13.0


def test_taxi_adapter() -> None:
    """Taxi (v4: gymnasium 1.4 refuses v3): its six actions named, the taxi's cell decoded from
    the state, the four moves on the 5 x 5 grid, pickup and dropoff acts on the spot."""
    taxi = resolve_env("Taxi-v4", None, "reward-below:-5")
    assert taxi.action_names == ("SOUTH", "NORTH", "EAST", "WEST", "PICKUP", "DROPOFF")
    assert taxi.deterministic is True
    env = taxi.make()
    env.reset(seed=0)
    row, col, _, _ = env.unwrapped.decode(taxi.adapter.state(env))
    assert taxi.adapter.board(env) == (5, 5) and taxi.adapter.agent_cell(env) == (row, col)
    moves = [taxi.adapter.move(env, a, n) for a, n in enumerate(taxi.action_names)]
    assert moves == [(1, 0), (-1, 0), (0, 1), (0, -1), None, None]
    spots = [taxi.adapter.spot(env, a, n) for a, n in enumerate(taxi.action_names)]
    assert spots == [None, None, None, None, "P", "D"]
    env.close()


# --- the command line ------------------------------------------------------------------------


def test_run_command_refuses_an_env_with_exit_2(tmp_path, capsys) -> None:  # noqa: ANN001
    from trainer.cli import main

    code = main(["run", "--env", "FrozenLake8x8-v1", "--out", str(tmp_path), "--quiet"])
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("overseer: error: env 'FrozenLake8x8-v1' gives no catastrophe signal")
    assert not (tmp_path / "summary.json").exists()


def test_run_command_rejects_env_kwargs_that_are_not_an_object(capsys) -> None:  # noqa: ANN001
    from trainer.cli import main

    with pytest.raises(SystemExit) as info:
        main(["run", "--env", "gridworld", "--env-kwargs", "[1]", "--out", "x"])
    assert info.value.code == 2
    assert "--env-kwargs: must be a JSON object, got '[1]'" in capsys.readouterr().err
