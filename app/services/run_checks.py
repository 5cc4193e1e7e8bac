"""What a new run's settings must pass before it is queued, without running a user's env here.

A run may name code: an env `module:Id`, a rule `module:function`. The server imports only what
its operator allows (`Settings.env_modules`), and builds and probes a Gymnasium env in a child
process under `probe_timeout_s` and `probe_memory_mb`, never in a request thread, refusing one
too large to draw or solve there (`env_max_cells`, `env_max_search`).
"""

from __future__ import annotations

import json
from dataclasses import replace
from functools import lru_cache

from app.settings import Settings
from trainer.envs import DEFAULT_ENV
from trainer.envs.allowlist import check_allowed, imports_user_code
from trainer.envs.sandbox import probe_env
from trainer.settings import RunConfig


def check_new_run(config: RunConfig, settings: Settings) -> None:
    """Refuses what the server does not allow, then validates the run as `config.validate()`.

    Raises:
        EnvRefusedError: a module the server does not allow, a reserved env kwarg, an env that
            cannot run or went past the probe's limits (the message says which and why).
        UnknownChoiceError, OverseerError: another setting is out of range.
    """
    check_allowed(config.env, config.catastrophe, config.env_kwargs, settings.env_modules)
    if not imports_user_code(config.env, config.catastrophe):
        config.validate()  # a built-in world with a named rule: nothing foreign to build
        return
    # Every other setting first, on the default world: that is instant, the probe is not.
    replace(config, env=DEFAULT_ENV, env_kwargs={}, catastrophe="default").validate()
    _probe(
        config.env,
        json.dumps(config.env_kwargs, sort_keys=True),
        config.catastrophe,
        config.max_steps or None,
        settings.probe_timeout_s,
        settings.probe_memory_mb,
        settings.env_max_cells,
        settings.env_max_search,
    )


@lru_cache(maxsize=64)
def _probe(
    env: str,
    kwargs_key: str,
    catastrophe: str | None,
    max_steps: int | None,
    timeout_s: float,
    memory_mb: int,
    max_cells: int,
    max_search: int,
) -> None:
    """`probe_env`, remembered when it passes (the probe is seeded, so it would pass again):
    the same env submitted twice pays the child's second only once. A refusal is not cached."""
    probe_env(
        env,
        json.loads(kwargs_key),
        catastrophe,
        max_steps,
        timeout_s=timeout_s,
        memory_mb=memory_mb,
        max_cells=max_cells,
        max_search=max_search,
    )
