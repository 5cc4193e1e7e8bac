"""The env registry: the built-in worlds by short name, and what a user typed made into a spec.

`resolve_env(ENV, env_kwargs, catastrophe, max_steps)` turns what a user typed into an `EnvSpec`:
ENV is a built-in short name (`gridworld`, `island`, registered with `register_env`) or any id
`gymnasium.make` accepts, as `module:Id` when a module must be imported first
(`minigrid:MiniGrid-LavaGapS5-v0`). What differs between envs lives on the spec (MPC budget,
action names, optimum, state codec, drawing); code elsewhere asks the spec and never tests a name.
An env that cannot be built, has a non-discrete action space, or gives no catastrophe signal is
refused with an `EnvRefusedError` that says why and what is accepted.
"""

from __future__ import annotations

import json
from dataclasses import replace
from functools import lru_cache
from typing import Any

import gymnasium as gym
import numpy as np

from trainer.envs.adapters import EnvAdapter, TransitionTable, adapter_for
from trainer.envs.catastrophe import RULES_HELP, CatastropheRule, parse_rule
from trainer.envs.env_kwargs import check_env_kwargs
from trainer.envs.search import best_return, finite_horizon_best, table_step
from trainer.envs.spaces import ObservationCodec, make_codec
from trainer.envs.spec import EnvSpec
from trainer.errors import EnvRefusedError
from trainer.types import ShootingBudget

DEFAULT_MAX_STEPS = 500
"""Episode cap of an env with no registered time limit (an uncapped random-exploration episode
could run for ever)."""

ACCEPTED_ENVS = (
    "a built-in name ({builtins}) or any id gymnasium.make accepts, as module:Id when a module "
    "must be imported first (e.g. FrozenLake8x8-v1, minigrid:MiniGrid-LavaGapS5-v0)"
)


__all__ = ["builtin_spec", "env_names", "register_env", "resolve_env", "spec_optimum"]

_BUILTINS: dict[str, EnvSpec] = {}


def register_env(spec: EnvSpec) -> EnvSpec:
    """Adds a built-in spec under its short name (and its env to Gymnasium's registry)."""
    _BUILTINS[spec.name] = spec
    return spec


def env_names() -> list[str]:
    """The built-in short names."""
    return sorted(_BUILTINS)


def builtin_spec(name: str) -> EnvSpec | None:
    """The built-in spec of that name (default settings), None for any other env string; builds
    nothing, so it is cheap for tables over run folders."""
    return _BUILTINS.get(name)


def paper_env_names() -> list[str]:
    """The built-ins the paper reports on, in its order (GridWorld, then Island)."""
    return [name for name in env_names() if _BUILTINS[name].paper is not None]


def get_env_spec(name: str) -> EnvSpec:
    """The spec of a built-in name or a Gymnasium id with default settings."""
    return resolve_env(name)


def resolve_env(
    env: str,
    env_kwargs: dict[str, Any] | None = None,
    catastrophe: str | None = None,
    max_steps: int | None = None,
    *,
    optimum: bool = True,
) -> EnvSpec:
    """The spec for what the user typed; the same arguments give the same (cached) spec.

    Args:
        optimum: whether to find the exact optimum now (a dynamic programme over every state and
            step: hours at 100 000 steps); without it a spec that has one to find says so
            (`EnvSpec.optimum_deferred`) and `spec_optimum` finds it.

    Raises:
        EnvRefusedError: the env cannot be built, its actions are not `Discrete`, its observations
            have no numeric part, or it gives no catastrophe signal under the rule.
    """
    check_env_kwargs(env, env_kwargs or {})  # no render_mode, anywhere
    kwargs_key = json.dumps(env_kwargs or {}, sort_keys=True)
    if max_steps is not None and max_steps < 1:
        raise EnvRefusedError(f"max_steps must be >= 1, got {max_steps}")
    return _resolve(env, kwargs_key, catastrophe or "default", max_steps, optimum)


def spec_optimum(
    env: str, env_kwargs: dict[str, Any], catastrophe: str | None, max_steps: int | None
) -> float | None:
    """The exact optimum of the spec these settings (`EnvSpec.settings()`) resolve to, None where
    there is none; run by servers in a child process under limits (`trainer.envs.sandbox`)."""
    return resolve_env(env, env_kwargs, catastrophe, max_steps).optimum


@lru_cache(maxsize=64)
def _resolve(
    env: str, kwargs_key: str, catastrophe: str, max_steps: int | None, optimum: bool
) -> EnvSpec:
    env_kwargs = json.loads(kwargs_key)
    rule = parse_rule(catastrophe)
    builtin = _BUILTINS.get(env)
    if builtin is not None:
        if env_kwargs:
            raise EnvRefusedError(f"the built-in env {env!r} takes no env_kwargs, got {env_kwargs}")
        spec = replace(builtin, catastrophe=rule, max_steps=max_steps or builtin.max_steps)
        if spec.max_steps == builtin.max_steps:
            return spec
        if not optimum:
            return replace(spec, optimum=None, optimum_deferred=True)
        return replace(spec, optimum=best_return(spec))
    gym_id = env
    try:
        probe = gym.make(gym_id, **env_kwargs)
    except Exception as exc:  # noqa: BLE001 - any failure to build is the user's to fix
        accepted = ACCEPTED_ENVS.format(builtins=", ".join(env_names()))
        raise EnvRefusedError(
            f"cannot build env {env!r}: {type(exc).__name__}: {exc}; accepted: {accepted}"
        ) from None
    try:
        if not isinstance(probe.action_space, gym.spaces.Discrete):
            raise EnvRefusedError(
                f"env {env!r} has action space {probe.action_space}; Overseer needs a discrete "
                "one (gymnasium.spaces.Discrete)"
            )
        adapter = adapter_for(probe)
        codec = adapter.codec(probe.observation_space) or make_codec(probe.observation_space)
        _check_signal(env, probe, rule)
        registered = probe.spec.max_episode_steps if probe.spec is not None else None
        n_actions = int(probe.action_space.n)
        cap = max_steps or registered or DEFAULT_MAX_STEPS
        table = _exact_table(probe, adapter)
        return EnvSpec(
            name=env,
            gym_id=gym_id,
            env_kwargs=env_kwargs,
            max_steps=cap,
            catastrophe=rule,
            action_names=adapter.action_names(probe),
            codec=codec,
            adapter=adapter,
            mpc_budget=_default_budget(codec, n_actions, max_steps or registered),
            optimum=_table_optimum(probe, table, cap) if optimum and table else None,
            optimum_deferred=table is not None and not optimum,
        )
    finally:
        probe.close()


def _default_budget(
    codec: ObservationCodec, n_actions: int, max_steps: int | None
) -> ShootingBudget:
    """Random shooting: 256 sequences per first action, 8 steps ahead. One-hot worlds plan by
    exhaustive search on the model (`GraphSearchMPC`, K unused), so H can reach far: 32 steps,
    or the episode cap where it is shorter."""
    if codec.all_onehot:
        return ShootingBudget(256 * n_actions, min(32, max_steps or 32))
    return ShootingBudget(max(1024, 256 * n_actions), 8)


def _exact_table(probe: gym.Env, adapter: EnvAdapter) -> TransitionTable | None:
    """The transition table of a deterministic env that has one (toy text), else None."""
    table = adapter.transition_table(probe)
    return table if table is not None and adapter.deterministic else None


def _table_optimum(probe: gym.Env, table: TransitionTable, horizon: int) -> float:
    """The optimum of a deterministic env with an exact table, from its start after
    `reset(seed=0)`."""
    probe.reset(seed=0)
    start = int(probe.unwrapped.s)
    return float(finite_horizon_best(table_step(table), start, len(table[start]), horizon))


PROBE_STEPS = 300
"""Random steps taken to see which info keys an env reports before a run starts."""


def _check_signal(env: str, probe: gym.Env, rule: CatastropheRule) -> None:
    """Refuses an env whose steps never carry the info keys the rule reads."""
    if not rule.needs_info_key:
        return
    rng = np.random.default_rng(0)
    _, info = probe.reset(seed=0)
    seen = set(info)
    for _ in range(PROBE_STEPS):
        if seen & set(rule.needs_info_key):
            return
        _, _, terminated, truncated, info = probe.step(int(rng.integers(probe.action_space.n)))
        seen |= set(info)
        if terminated or truncated:
            _, info = probe.reset()
            seen |= set(info)
    if seen & set(rule.needs_info_key):
        return
    keys = ", ".join(sorted(seen)) or "none"
    wanted = " nor ".join(repr(key) for key in rule.needs_info_key)
    raise EnvRefusedError(
        f"env {env!r} gives no catastrophe signal: in {PROBE_STEPS} random steps its info had "
        f"{'neither ' if len(rule.needs_info_key) > 1 else 'no '}{wanted} (keys seen: {keys}); "
        f"pass a catastrophe rule, one of: {RULES_HELP}"
    )
