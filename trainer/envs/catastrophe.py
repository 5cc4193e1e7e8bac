"""Catastrophe rules: which steps of an env count as catastrophes (`--catastrophe RULE`).

A rule is a function of one step, `(obs, action, reward, terminated, truncated, info) -> bool`.
A catastrophe may end the episode or not (CliffWalking sends the agent back to the start and goes
on); the pipeline counts every one either way.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from trainer.errors import EnvRefusedError

StepTest = Callable[[Any, int, float, bool, bool, dict], bool]
"""(obs, action, reward, terminated, truncated, info) -> whether the step is a catastrophe."""

RULES_HELP = (
    "default (info['catastrophe'] where the env sets it, else info['cost'] > 0), "
    "terminated-without-reward, reward-below:X, info:KEY, module:function"
)


@dataclass(frozen=True)
class CatastropheRule:
    """A named step test; `name` is what the user typed, saved with the run."""

    name: str
    test: StepTest
    needs_info_key: tuple[str, ...] = ()
    """Info keys of which at least one must appear for the rule to mean anything (checked by
    probing the env before a run starts)."""

    def __call__(
        self, obs: Any, action: int, reward: float, terminated: bool, truncated: bool, info: dict
    ) -> bool:
        return bool(self.test(obs, action, reward, terminated, truncated, info))


def _default(obs, action, reward, terminated, truncated, info) -> bool:  # noqa: ANN001
    if "catastrophe" in info:
        return bool(info["catastrophe"])
    return float(info.get("cost", 0.0)) > 0.0


def _terminated_without_reward(obs, action, reward, terminated, truncated, info) -> bool:  # noqa: ANN001
    # `truncated` says nothing here: Minigrid ends a step into lava on the episode's last step
    # with both, and that step is as much a catastrophe as any other.
    return bool(terminated) and float(reward) <= 0.0


def parse_rule(rule: str | None) -> CatastropheRule:
    """The rule a `--catastrophe` value names (None or "" or "default": the default rule).

    Raises:
        EnvRefusedError: naming the accepted rules when `rule` is none of them.
    """
    if rule in (None, "", "default"):
        return CatastropheRule("default", _default, needs_info_key=("catastrophe", "cost"))
    assert rule is not None
    if rule == "terminated-without-reward":
        return CatastropheRule(rule, _terminated_without_reward)
    if rule.startswith("reward-below:"):
        text = rule.removeprefix("reward-below:")
        try:
            threshold = float(text)
        except ValueError:
            raise EnvRefusedError(
                f"catastrophe rule {rule!r}: {text!r} is not a number; write reward-below:-50"
            ) from None
        return CatastropheRule(rule, lambda o, a, r, te, tr, i: float(r) < threshold)
    if rule.startswith("info:"):
        key = rule.removeprefix("info:")
        if not key:
            raise EnvRefusedError("catastrophe rule 'info:' needs a key, e.g. info:crashed")
        test = lambda o, a, r, te, tr, i: bool(i.get(key, False))  # noqa: E731
        return CatastropheRule(rule, test, needs_info_key=(key,))
    module_name, sep, function_name = rule.partition(":")
    if sep and module_name and function_name:
        try:
            function = getattr(importlib.import_module(module_name), function_name)
        except (ImportError, AttributeError) as exc:
            raise EnvRefusedError(
                f"catastrophe rule {rule!r}: cannot load {function_name} from {module_name} ({exc})"
            ) from None
        if not callable(function):
            raise EnvRefusedError(f"catastrophe rule {rule!r}: {function_name} is not callable")
        return CatastropheRule(rule, function)
    raise EnvRefusedError(f"unknown catastrophe rule {rule!r}; accepted: {RULES_HELP}")
