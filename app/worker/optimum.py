"""A run's exact optimum (its summary's `optimum`), searched for beside the run, under limits.

The search is a dynamic programme over every state and step of the env (hours for gridworld at
100 000 steps); done in the worker's own process, as `config.spec()` does for `overseer run`, it
held the run back that long with no bound on its memory. Here the worker builds the run's spec
without it, the run starts at once, and the search runs meanwhile in a child process under the
server's `best_return_timeout_s` and `probe_memory_mb` (`trainer.envs.sandbox.search_optimum`,
as the web process finds a run page's best return). A search a limit stops leaves the optimum
unknown and the run goes on: its summary says so (`optimum_status` "too-large").
"""

from __future__ import annotations

import threading
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

from app.settings import Settings
from trainer.envs.sandbox import search_optimum
from trainer.envs.spec import EnvSpec
from trainer.settings import RunConfig


@dataclass
class OptimumSearch:
    """The run's spec without its optimum, and the search for it, started at once."""

    spec: EnvSpec
    _found: Future[tuple[float | None, str]] | None

    @classmethod
    def start(cls, config: RunConfig, settings: Settings) -> OptimumSearch:
        config.validate()  # what is wrong with the config, in its words, before any search
        spec = config.spec(optimum=False)
        if not spec.optimum_deferred:  # known already (a built-in at its own length), or none
            return cls(spec, None)
        found: Future[tuple[float | None, str]] = Future()

        def search() -> None:
            try:
                found.set_result(
                    search_optimum(
                        spec.settings(),
                        timeout_s=settings.best_return_timeout_s,
                        memory_mb=settings.probe_memory_mb,
                    )
                )
            except BaseException as exc:  # noqa: BLE001 - the run's end reads it
                found.set_exception(exc)

        # A daemon: a worker that stops (its run handed back) does not wait for the search.
        threading.Thread(target=search, name="optimum", daemon=True).start()
        return cls(spec, found)

    def summary(self) -> dict[str, Any]:
        """The summary's `optimum`, as a headless run's summary has it, and `optimum_status`
        "too-large" only where a limit stopped the search (so a worker's summary of a run is the
        local pool's whenever the optimum was found); waits for the search, which its limit
        bounds."""
        if self._found is None:
            return {"optimum": self.spec.optimum}
        optimum, status = self._found.result()
        return {"optimum": optimum} | ({"optimum_status": status} if status == "too-large" else {})
