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
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

from trainer.envs import EnvSpec
from trainer.envs.sandbox import search_optimum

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
        self._waiting: dict[str, list[Callable[[], None]]] = {}
        """What to call when a search under way ends, by its key."""
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(SEARCHES, thread_name_prefix="best-return")

    def set_limits(self, timeout_s: float, memory_mb: int) -> None:
        self.timeout_s, self.memory_mb = timeout_s, memory_mb

    def of(self, spec: EnvSpec, on_found: Callable[[], None] | None = None) -> BestReturn:
        """What is known now; starts the search where it has not started. Never waits.

        Args:
            on_found: called once (from the search's thread) when a search still under way ends,
                so a live page shows the answer at once instead of at its next refresh.
        """
        if spec.optimum is not None:
            return BestReturn(spec.optimum, "known")
        if not spec.optimum_deferred:
            return NONE
        key = repr(sorted(spec.settings().items()))
        with self._lock:
            known = self._known.get(key)
            if known is None:
                self._known[key] = COMPUTING
                self._pool.submit(self._search, key, spec.settings())
            if known is None or known is COMPUTING:
                waiting = self._waiting.setdefault(key, [])
                if on_found is not None and on_found not in waiting:  # a page asks each refresh
                    waiting.append(on_found)
                return COMPUTING
            return known

    def _search(self, key: str, settings: dict) -> None:
        value, status = search_optimum(settings, timeout_s=self.timeout_s, memory_mb=self.memory_mb)
        with self._lock:
            self._known[key] = BestReturn(value, status)
            waiting = self._waiting.pop(key, [])
        for wake in waiting:
            try:
                wake()
            except Exception:  # noqa: BLE001 - one page's failure is not the search's
                log.exception("telling a page the best return of %s failed", settings)

    def forget(self) -> None:
        """Drops what is known (tests)."""
        with self._lock:
            self._known.clear()
            self._waiting.clear()


best_returns = BestReturns()
"""The process's one store; `create_app` sets its limits from the settings."""
