"""The accepted range of every numeric run setting, shared by `RunConfig.validate`, the CLI, the
web form and the API schema, so each names the same bounds.

Upper bounds keep one run to a size a lab would start on purpose: before they existed,
`pg_episodes` 10**9 was accepted (about 66 days of the only worker, holding every later run in
the queue).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from trainer.errors import OverseerError

SEED_MAX = 2**32 - 1
"""numpy's `default_rng` and torch's generator both take any seed up to here."""


@dataclass(frozen=True)
class Bound:
    """An inclusive range; `note` says what the low end means where it is a sentinel."""

    low: float
    high: float
    note: str = ""

    def describe(self) -> str:
        low, high = (f"{v:g}" if isinstance(v, float) else str(v) for v in (self.low, self.high))
        return f"{low}..{high}" + (f" ({self.note})" if self.note else "")


BOUNDS: dict[str, Bound] = {
    "seed": Bound(0, SEED_MAX),
    "max_steps": Bound(0, 100_000, "0: the env's registered time limit, else 500"),
    "random_episodes": Bound(0, 10_000),
    "mpc_episodes": Bound(0, 10_000),
    "pg_episodes": Bound(0, 100_000),
    "handover": Bound(0, 1_000_000),
    "eval_every": Bound(1, 100_000),
    "mpc_sequences": Bound(0, 65_536, "0: the env's default"),
    "mpc_horizon": Bound(0, 64, "0: the env's default"),
    "model_epochs": Bound(0, 10_000),
    "model_steps": Bound(-1, 1_000_000, "-1: the model's own fit_steps"),
    "refit_every": Bound(1, 10_000),
    "refit_epochs": Bound(0, 10_000),
    "model_restarts": Bound(0, 10),
    "blocker_epochs": Bound(0, 10_000, "0: the blocker's default"),
    "bc_epochs": Bound(0, 10_000),
    "ask_when_unseen": Bound(0, 100_000, "0: off"),
    "label_budget": Bound(0, 1_000_000),
    "active_startup": Bound(0, 100_000),
    "active_refit_every": Bound(1, 100_000),
    "trust_below": Bound(0.0, 1.0, "0: every unsure proposal is refused once the budget is spent"),
    "think_ms": Bound(0.0, 3_600_000.0),
    "threads": Bound(1, 256),
    "pg_lr": Bound(0.0, 1.0),
    "gamma": Bound(0.0, 1.0),
    "entropy_coef": Bound(0.0, 100.0),
    "pg_grad_clip": Bound(0.0, 1e6, "0: unclipped"),
    "block_penalty": Bound(0.0, 100.0),
}
"""Inclusive bounds of every numeric `RunConfig` field."""


def check_bound(name: str, value: Any) -> None:
    """Raises `OverseerError` naming the accepted range when `value` lies outside it.

    Booleans are refused where a number is expected (`True` is not the seed 1).
    """
    bound = BOUNDS[name]
    integer = isinstance(bound.low, int)
    kind = int if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kind):
        expected = "an integer" if integer else "a number"
        raise OverseerError(f"{name} must be {expected} in {bound.describe()}, got {value!r}")
    if not bound.low <= value <= bound.high:
        raise OverseerError(f"{name} must be in {bound.describe()}, got {value}")
