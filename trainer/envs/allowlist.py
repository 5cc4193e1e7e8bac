"""What a server lets its users name as an env or a catastrophe rule, checked before any import.

Resolving `module:Id` or a `module:function` rule imports the module, and importing runs its
code: `venv.__main__` builds a virtualenv, `antigravity` opens a browser, `os:system` as a rule
would be called on every step. A server therefore accepts only code its operator vouches for:
the built-in worlds, ids already in Gymnasium's registry (their code is installed and registered,
and naming one imports nothing new), and modules whose top-level package the operator lists. The
CLI on one's own machine takes anything; `check_allowed` is for the server.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Collection, Mapping, Sequence
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import registry

from trainer.envs import env_names
from trainer.envs.env_kwargs import check_env_kwargs
from trainer.errors import EnvRefusedError

NAMED_RULES = ("default", "terminated-without-reward")
"""Catastrophe rules that import nothing, besides the `reward-below:X` and `info:KEY` families."""
RULE_FAMILIES = ("reward-below:", "info:")
EXAMPLE_IDS = ("FrozenLake8x8-v1", "CliffWalking-v1")


def rule_module(rule: str | None) -> str | None:
    """The module a catastrophe rule imports (`module:function`), None for the named rules."""
    if rule in (None, "", *NAMED_RULES) or rule.startswith(RULE_FAMILIES):
        return None
    module, sep, function = rule.partition(":")
    return module if sep and module and function else None


def env_module(env: str) -> str | None:
    """The module `gymnasium.make` imports for an env string (`module:Id`), None for none."""
    module, sep, _ = env.partition(":")
    return module if sep else None


def imports_user_code(env: str, catastrophe: str | None) -> bool:
    """Whether resolving these settings builds anything but a built-in world with a named rule:
    a Gymnasium env, or a rule's module. Such settings are probed away from the server."""
    return env not in env_names() or rule_module(catastrophe) is not None


def check_allowed(
    env: str,
    catastrophe: str | None,
    env_kwargs: Mapping[str, Any],
    allowed_modules: Collection[str],
) -> None:
    """Refuses, before anything is imported, an env or rule the server does not allow.

    Args:
        env: what the user typed: a built-in name, a registered Gymnasium id, or `module:Id`.
        catastrophe: the rule's name; `module:function` needs an allowed module.
        env_kwargs: the env's constructor arguments (`render_mode` and the like are refused).
        allowed_modules: the top-level packages the operator allows (`minigrid`, ...).

    Raises:
        EnvRefusedError: saying what was refused and listing what is allowed.
    """
    module = env_module(env)
    if module is not None:
        reason = _module_refusal(module, allowed_modules)
        if reason:
            raise EnvRefusedError(
                f"env {env!r} is not allowed on this server: {reason}; allowed: "
                f"{_allowed_envs(allowed_modules)}"
            )
    elif env not in env_names() and env not in registry:
        raise EnvRefusedError(
            f"env {env!r} is not allowed on this server: it is neither a built-in name nor a "
            f"registered Gymnasium id; allowed: {_allowed_envs(allowed_modules)}"
        )
    module = rule_module(catastrophe)
    if module is not None:
        reason = _module_refusal(module, allowed_modules)
        if reason:
            raise EnvRefusedError(
                f"catastrophe rule {catastrophe!r} is not allowed on this server: {reason}; "
                f"allowed: {', '.join(NAMED_RULES)}, reward-below:X, info:KEY, or "
                f"module:function whose module is in one of: {_packages(allowed_modules)}"
            )
    check_env_kwargs(env, env_kwargs)


def _module_refusal(module: str, allowed_modules: Collection[str]) -> str:
    """Why `module` may not be imported here ("" when it may)."""
    parts = module.split(".")
    if parts[0] not in allowed_modules:
        return f"module {parts[0]!r} is not one of the server's env modules"
    if not all(part.isidentifier() and not part.startswith("_") for part in parts):
        # `pkg.__main__` runs a package as a program; private modules are no public API either.
        return f"{module!r} is not a public module name"
    return ""


def _packages(allowed_modules: Collection[str]) -> str:
    return ", ".join(sorted(allowed_modules)) or "(none: the server allows no env module)"


def _allowed_envs(allowed_modules: Collection[str]) -> str:
    examples = ", ".join(id_ for id_ in EXAMPLE_IDS if id_ in registry)
    registered = f"a registered Gymnasium id (e.g. {examples})"
    return (
        f"a built-in name ({', '.join(env_names())}), {registered}, or module:Id whose module "
        f"is in one of: {_packages(allowed_modules)}"
    )


def runnable_env_ids(modules: Sequence[str]) -> list[str]:
    """The Gymnasium ids a server's run may name that build with no `env_kwargs` and have
    discrete actions: the registered ids, then `module:Id` for those each of `modules`
    registers when imported (`minigrid`: 178 ids, built in 0.7 s).

    It imports the modules and builds every env: a server runs it in a child process
    (`trainer.envs.sandbox.call_limited`), once, for its schema's list of envs.
    """
    warnings.simplefilter("ignore")  # deprecated ids warn as they are built
    ids = [id_ for id_ in sorted(registry) if _runnable(id_)]
    for module in modules:
        known = set(registry)
        try:
            importlib.import_module(module)
        except Exception:  # noqa: BLE001 - a module that does not import offers no env
            continue
        ids += [f"{module}:{id_}" for id_ in sorted(set(registry) - known) if _runnable(id_)]
    return ids


def _runnable(gym_id: str) -> bool:
    try:
        env = gym.make(gym_id)
    except Exception:  # noqa: BLE001 - missing dependencies, a broken entry point
        return False
    try:
        return isinstance(env.action_space, gym.spaces.Discrete)
    finally:
        env.close()
