"""A server's allowlist: what it lets a run name, decided before anything is imported."""

from __future__ import annotations

import sys

import pytest

from trainer.envs import resolve_env
from trainer.envs.allowlist import check_allowed, imports_user_code, rule_module
from trainer.envs.catastrophe import parse_rule
from trainer.errors import EnvRefusedError

ALLOWED_ENVS = (
    "a built-in name (gridworld, island), a registered Gymnasium id (e.g. FrozenLake8x8-v1, "
    "CliffWalking-v1), or module:Id whose module is in one of: minigrid, my_envs"
)
MODULES = ("minigrid", "my_envs")


@pytest.mark.parametrize(
    ("env", "catastrophe"),
    [
        ("gridworld", None),
        ("island", "default"),
        ("FrozenLake8x8-v1", "terminated-without-reward"),
        ("overseer/GridWorld-v0", "info:lava"),
        ("CliffWalking-v1", "reward-below:-50"),
        ("minigrid:MiniGrid-LavaGapS5-v0", "minigrid.core:anything"),
        ("my_envs.maze:Maze-v0", "my_envs:crashed"),
        ("gridworld", "info:os"),
    ],
)
def test_allowed_settings_pass(env: str, catastrophe: str | None) -> None:
    check_allowed(env, catastrophe, {"is_slippery": False}, MODULES)


@pytest.mark.parametrize(
    ("env", "reason"),
    [
        ("venv.__main__:FrozenLake-v1", "module 'venv' is not one of the server's env modules"),
        ("this:X", "module 'this' is not one of the server's env modules"),
        ("minigridx:X-v0", "module 'minigridx' is not one of the server's env modules"),
        ("minigrid.__main__:X-v0", "'minigrid.__main__' is not a public module name"),
        ("minigrid._private:X-v0", "'minigrid._private' is not a public module name"),
        ("minigrid..x:X-v0", "'minigrid..x' is not a public module name"),
        ("mars", "it is neither a built-in name nor a registered Gymnasium id"),
        ("FrozenLake", "it is neither a built-in name nor a registered Gymnasium id"),
    ],
)
def test_refused_env_says_why_and_what_is_allowed(env: str, reason: str) -> None:
    with pytest.raises(EnvRefusedError) as caught:
        check_allowed(env, None, {}, MODULES)
    assert str(caught.value) == (
        f"env {env!r} is not allowed on this server: {reason}; allowed: {ALLOWED_ENVS}"
    )


@pytest.mark.parametrize("rule", ["os:system", "builtins:print", "antigravity:fly"])
def test_refused_rule_says_why_and_what_is_allowed(rule: str) -> None:
    with pytest.raises(EnvRefusedError) as caught:
        check_allowed("gridworld", rule, {}, MODULES)
    module = rule.partition(":")[0]
    assert str(caught.value) == (
        f"catastrophe rule {rule!r} is not allowed on this server: module {module!r} is not one "
        "of the server's env modules; allowed: default, terminated-without-reward, "
        "reward-below:X, info:KEY, or module:function whose module is in one of: minigrid, my_envs"
    )


def test_a_server_with_no_env_modules_says_so() -> None:
    with pytest.raises(EnvRefusedError) as caught:
        check_allowed("minigrid:MiniGrid-LavaGapS5-v0", None, {}, ())
    assert str(caught.value).endswith(
        "or module:Id whose module is in one of: (none: the server allows no env module)"
    )


@pytest.mark.parametrize("mode", ["human", "rgb_array", None])
def test_render_mode_in_env_kwargs_is_refused_whatever_its_value(mode: str | None) -> None:
    with pytest.raises(EnvRefusedError) as caught:
        check_allowed("FrozenLake-v1", None, {"render_mode": mode}, MODULES)
    assert str(caught.value) == (
        "env 'FrozenLake-v1': env_kwargs may not set 'render_mode': the pipeline picks its own "
        "(rgb_array for the frames it shows); a window or device mode such as human would open "
        "on the host"
    )


def test_reserved_env_kwargs_are_refused_by_resolve_env_too() -> None:
    """The CLI has no allowlist, but the pipeline's own make arguments are refused there too."""
    with pytest.raises(EnvRefusedError) as caught:
        resolve_env("FrozenLake-v1", {"max_episode_steps": 5})
    assert str(caught.value) == (
        "env 'FrozenLake-v1': env_kwargs may not set 'max_episode_steps': set the run's "
        "max_steps instead"
    )


def test_nothing_is_imported_to_decide() -> None:
    with pytest.raises(EnvRefusedError):
        check_allowed("antigravity:X", None, {}, MODULES)
    with pytest.raises(EnvRefusedError):
        check_allowed("gridworld", "this:x", {}, MODULES)
    assert "antigravity" not in sys.modules and "this" not in sys.modules


@pytest.mark.parametrize(
    "rule", [None, "", "default", "terminated-without-reward", "reward-below:-5", "info:os:x"]
)
def test_named_rules_import_nothing(rule: str | None) -> None:
    """`rule_module` reads rules as `parse_rule` does: a named rule is parsed with no import."""
    assert rule_module(rule) is None
    before = set(sys.modules)
    parse_rule(rule)
    assert set(sys.modules) == before


def test_module_rules_name_their_module() -> None:
    assert rule_module("my_envs.rules:crashed") == "my_envs.rules"
    assert rule_module("os:") is None  # not a rule parse_rule would import: it refuses it


@pytest.mark.parametrize(
    ("env", "catastrophe", "probed"),
    [
        ("gridworld", None, False),
        ("island", "reward-below:-5", False),
        ("gridworld", "my_envs:crashed", True),
        ("FrozenLake-v1", None, True),
        ("minigrid:MiniGrid-LavaGapS5-v0", "terminated-without-reward", True),
    ],
)
def test_only_foreign_code_is_probed(env: str, catastrophe: str | None, probed: bool) -> None:
    assert imports_user_code(env, catastrophe) is probed
