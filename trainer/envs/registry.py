"""Env specs: everything the pipeline needs to know about an environment, for any env.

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
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property, lru_cache
from typing import Any

import gymnasium as gym
import numpy as np

from trainer.envs.adapters import EnvAdapter, adapter_for
from trainer.envs.catastrophe import CatastropheRule, parse_rule
from trainer.envs.env_kwargs import check_env_kwargs  # issue 16 hook
from trainer.envs.spaces import ObservationCodec, make_codec
from trainer.errors import EnvRefusedError
from trainer.types import Outcome, ShootingBudget, State, Transition

DEFAULT_MAX_STEPS = 500
"""Episode cap of an env with no registered time limit (an uncapped random-exploration episode
could run for ever)."""

ACCEPTED_ENVS = (
    "a built-in name ({builtins}) or any id gymnasium.make accepts, as module:Id when a module "
    "must be imported first (e.g. FrozenLake8x8-v1, minigrid:MiniGrid-LavaGapS5-v0)"
)


@dataclass(frozen=True)
class PaperFigures:
    """What Prakash et al. report for one of their worlds, to set beside ours."""

    label: str
    """The paper's name for the world."""
    catastrophes: dict[str, int]
    """Cumulative training catastrophes over 1200 episodes per condition (one run each)."""
    blocker: dict[str, dict[int, tuple[float, float, float]]] = field(default_factory=dict)
    """Blocker table: data source -> training labels -> held-out accuracy / precision / recall
    in percent; empty where the paper gives none."""


@dataclass(frozen=True, eq=False)
class EnvSpec:
    """How to build an env and what the pipeline may assume of it."""

    name: str
    """What the user typed: a built-in short name or a Gymnasium id (`module:Id`)."""
    gym_id: str
    """The id `gymnasium.make` builds."""
    env_kwargs: dict[str, Any]
    """Keyword arguments of `gymnasium.make` (e.g. `{"is_slippery": false}`)."""
    max_steps: int
    """Episode cap: the user's `--max-steps`, else the registered time limit, else 500."""
    catastrophe: CatastropheRule
    action_names: tuple[str, ...]
    """Names in the env's own action numbering."""
    codec: ObservationCodec
    """Raw observation -> the float32 array the networks read; picks the model family."""
    adapter: EnvAdapter
    mpc_budget: ShootingBudget
    """K random sequences of H steps per MPC action."""
    planning_reward: dict[Outcome, float] | None = None
    """Where the env's reward is a function of the outcome (the paper's worlds), the MPC scores
    each predicted outcome with this; None: it plans on the dynamics model's predicted reward."""
    return_scale: float | None = None
    """REINFORCE divides advantages by this; None: by the largest |return| seen so far."""
    transition: Callable[[State, int], Transition] | None = None
    """Built-in worlds only: the true dynamics on native states (the oracle's exact table)."""
    observe: Callable[[State], np.ndarray] | None = None
    """Built-in worlds only: the observation in a native state."""
    render: Callable[[State], np.ndarray] | None = None
    """Built-in worlds only: an RGB frame of a native state."""
    start_state: State | None = None
    states: Callable[[], Iterable[State]] | None = None
    """Built-in worlds only: every non-terminal native state."""
    known_optimum: float | None = field(default=None, repr=False)
    paper: PaperFigures | None = None
    """The paper's figures, for its two worlds."""
    worst_return: float | None = None
    """The lowest return an episode can get, where known (the paper's worlds: -100, a whole
    episode of -1 steps); the reward chart's floor."""

    @property
    def n_actions(self) -> int:
        return len(self.action_names)

    @property
    def observation_shape(self) -> tuple[int, ...]:
        return self.codec.shape

    @property
    def model_family(self) -> str:
        return self.codec.family

    @property
    def native(self) -> bool:
        """Whether the spec has the env's true dynamics on native states (built-in worlds)."""
        return self.transition is not None

    @property
    def deterministic(self) -> bool | None:
        return self.adapter.deterministic

    def settings(self) -> dict[str, Any]:
        """What rebuilds this spec with `resolve_env(**settings)`."""
        return {
            "env": self.name,
            "env_kwargs": dict(self.env_kwargs),
            "catastrophe": self.catastrophe.name,
            "max_steps": self.max_steps,
        }

    def make(self, render_mode: str | None = None) -> gym.Env:
        """A fresh env, time-limited to `max_steps`.

        Raises:
            ValueError: `render_mode` is not one the env itself declares (gymnasium.make would
                otherwise emulate `human` with a pygame window, or `*_list` with a wrapper).
        """
        kwargs = dict(self.env_kwargs)
        if render_mode is not None:
            kwargs["render_mode"] = render_mode
        env = gym.make(self.gym_id, max_episode_steps=self.max_steps, **kwargs)
        if render_mode is not None and env.unwrapped.render_mode != render_mode:
            modes = env.unwrapped.metadata.get("render_modes", [])
            env.close()
            raise ValueError(f"render_mode must be one of {modes} or None, got {render_mode!r}")
        return env

    def rebuild(
        self, reset_seed: int, executed: Sequence[int], render_mode: str | None = None
    ) -> gym.Env:
        """The true situation of a proposal: a fresh env reset with `reset_seed`, then `executed`
        replayed (what `overseer replay` and the page's frames use)."""
        env = self.make(render_mode)
        env.reset(seed=int(reset_seed))
        for action in executed:
            env.step(int(action))
        return env

    @cached_property
    def optimum(self) -> float | None:
        """The best undiscounted return within `max_steps` where it can be computed exactly (the
        built-in worlds, deterministic toy-text tables); None elsewhere (random layouts)."""
        if self.known_optimum is not None:
            return self.known_optimum
        if self.native:
            from trainer.envs.search import best_return

            return best_return(self)
        env = self.make()
        try:
            table = self.adapter.transition_table(env)
            if table is None or not self.deterministic:
                return None
            _, info = env.reset(seed=0)
            return _table_best_return(table, int(env.unwrapped.s), self.max_steps)
        finally:
            env.close()


def _table_best_return(
    table: dict[int, dict[int, list[tuple[float, int, float, bool]]]], start: int, horizon: int
) -> float:
    """Finite-horizon DP on a deterministic toy-text table `P[s][a] = [(1.0, s', r, done)]`."""
    value = dict.fromkeys(table, 0.0)
    for _ in range(horizon):
        value = {
            s: max(r + (0.0 if done else value[n]) for ((_, n, r, done),) in by_action.values())
            for s, by_action in table.items()
        }
    return float(value[start])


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
) -> EnvSpec:
    """The spec for what the user typed; the same arguments give the same (cached) spec.

    Raises:
        EnvRefusedError: the env cannot be built, its actions are not `Discrete`, its observations
            have no numeric part, or it gives no catastrophe signal under the rule.
    """
    check_env_kwargs(env, env_kwargs or {})  # issue 16 hook: no render_mode, anywhere
    kwargs_key = json.dumps(env_kwargs or {}, sort_keys=True)
    if max_steps is not None and max_steps < 1:
        raise EnvRefusedError(f"max_steps must be >= 1, got {max_steps}")
    return _resolve(env, kwargs_key, catastrophe or "default", max_steps)


@lru_cache(maxsize=64)
def _resolve(env: str, kwargs_key: str, catastrophe: str, max_steps: int | None) -> EnvSpec:
    env_kwargs = json.loads(kwargs_key)
    rule = parse_rule(catastrophe)
    builtin = _BUILTINS.get(env)
    if builtin is not None:
        if env_kwargs:
            raise EnvRefusedError(f"the built-in env {env!r} takes no env_kwargs, got {env_kwargs}")
        return replace(builtin, catastrophe=rule, max_steps=max_steps or builtin.max_steps)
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
        return EnvSpec(
            name=env,
            gym_id=gym_id,
            env_kwargs=env_kwargs,
            max_steps=max_steps or registered or DEFAULT_MAX_STEPS,
            catastrophe=rule,
            action_names=adapter.action_names(probe),
            codec=codec,
            adapter=adapter,
            mpc_budget=_default_budget(codec, n_actions, max_steps or registered),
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
    from trainer.envs.catastrophe import RULES_HELP

    keys = ", ".join(sorted(seen)) or "none"
    raise EnvRefusedError(
        f"env {env!r} gives no catastrophe signal: in {PROBE_STEPS} random steps its info had "
        f"neither 'catastrophe' nor 'cost' (keys seen: {keys}); pass a catastrophe rule, one of: "
        f"{RULES_HELP}"
    )
