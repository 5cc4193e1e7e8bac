"""A run's best return (the reward chart's top), found in a child process, never in a request.

The exact optimum is a dynamic programme over every state and step of the env
(`trainer.envs.search`): hours for gridworld at 100 000 steps, 27 s a page view for a 250 x 250
FrozenLake. The web process builds its specs without it (`resolve_env(..., optimum=False)`); the
first page that needs one starts its search in `python -m trainer.envs.sandbox` under a time and a
memory limit, on a thread of its own, and every page until then says "computing...". The answer
(or "too large to compute" when a limit stopped it) is kept for the life of the process.
"""

from __future__ import annotations

import logging
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

from trainer.envs import EnvSpec
from trainer.envs.sandbox import ChildFailed, call_limited
from trainer.errors import OverseerError

log = logging.getLogger("overseer.best_return")

SEARCHES = 1
"""Searches at a time: each is a child process busy on one core."""


@dataclass(frozen=True)
class BestReturn:
    """What is known of a spec's best return."""

    value: float | None = None
    """The optimum, once found; None while it is being found, or where there is none."""
    status: str = "none"
    """`known`, `none` (the env has no exact optimum), `computing` or `too-large`."""

    def label(self) -> str | None:
        """What the run page says beside its reward chart (nothing where there is no optimum)."""
        if self.status == "known":
            return f"best return: {self.value:g}"
        return {
            "computing": "best return: computing...",
            "too-large": "best return: too large to compute",
        }.get(self.status)


NONE = BestReturn()
COMPUTING = BestReturn(status="computing")
TOO_LARGE = BestReturn(status="too-large")


class BestReturns:
    """The best returns this process knows, each searched for once, in a child under limits."""

    def __init__(self, timeout_s: float = 60.0, memory_mb: int = 2048) -> None:
        self.timeout_s, self.memory_mb = timeout_s, memory_mb
        self._known: dict[str, BestReturn] = {}
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(SEARCHES, thread_name_prefix="best-return")

    def set_limits(self, timeout_s: float, memory_mb: int) -> None:
        self.timeout_s, self.memory_mb = timeout_s, memory_mb

    def of(self, spec: EnvSpec) -> BestReturn:
        """What is known now; starts the search where it has not started. Never waits."""
        if spec.optimum is not None:
            return BestReturn(spec.optimum, "known")
        if not spec.optimum_deferred:
            return NONE
        key = repr(sorted(spec.settings().items()))
        with self._lock:
            known = self._known.get(key)
            if known is not None:
                return known
            self._known[key] = COMPUTING
        self._pool.submit(self._search, key, spec.settings())
        return COMPUTING

    def _search(self, key: str, settings: dict) -> None:
        try:
            value = call_limited(
                "trainer.envs.registry:spec_optimum",
                settings,
                timeout_s=self.timeout_s,
                memory_mb=self.memory_mb,
            )
            found = NONE if value is None else BestReturn(float(value), "known")
        except ChildFailed as failed:
            log.warning("best return of %s not found: %s", settings, failed)
            found = TOO_LARGE if failed.kind in ("time", "memory") else NONE
        except OverseerError as error:
            log.warning("best return of %s not found: %s", settings, error)
            found = NONE
        with self._lock:
            self._known[key] = found

    def forget(self) -> None:
        """Drops what is known (tests)."""
        with self._lock:
            self._known.clear()


best_returns = BestReturns()
"""The process's one store; `create_app` sets its limits from the settings."""
