"""A worker's CPU priority follows who waits on its work.

A run a person oversees is on that person's path: between their decision and the next proposal
the worker's step is what they wait for, so it runs at the server's priority. The work nobody
waits on (a run past its last human question, an oracle's run, an external run's blocker fit, a
run's optimum search) runs at `BACKGROUND_NICE`, so the pages people wait on and the runs they
oversee come first. Issue 15 measured it: with every worker at nice 10, the person's own run
waited behind the runs training flat out beside it.

A Linux nice value belongs to a thread, and an unprivileged thread may raise its own but never
lower it again; so each run and each fit goes on a thread of its own, which lowers itself when
its work no longer has anyone waiting, and takes its priority with it when it ends.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
from collections.abc import Callable
from typing import TypeVar

log = logging.getLogger("overseer.worker")
R = TypeVar("R")

BACKGROUND_NICE = 10
"""The nice value of the work nobody waits on (the server and a person's run: 0)."""


def thread_nice() -> int:
    """The calling thread's nice value (the process's where threads have none of their own)."""
    if sys.platform != "linux":
        return os.getpriority(os.PRIO_PROCESS, 0)
    return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())


def lower_this_thread(nice: int = BACKGROUND_NICE) -> None:
    """Raises the calling thread's nice value to `nice` (never lowers it: that needs privileges).
    Only on Linux, where a nice value is a thread's own; elsewhere the priority stays as it is."""
    if sys.platform != "linux":
        return
    tid = threading.get_native_id()
    try:
        if os.getpriority(os.PRIO_PROCESS, tid) < nice:
            os.setpriority(os.PRIO_PROCESS, tid, nice)
    except OSError as exc:  # a sandbox that forbids it: the work runs, at the priority it has
        log.warning("could not lower the priority of thread %s: %s", tid, exc)


def on_own_thread(name: str, work: Callable[..., R], *args: object, background: bool = False) -> R:
    """`work(*args)` on a thread of its own (lowered at once with `background`); returns its result
    or raises its exception here. A daemon: a second stop signal still exits the process at
    once, as it did when the work ran on the main thread."""
    outcome: dict[str, object] = {}

    def target() -> None:
        if background:
            lower_this_thread()
        try:
            outcome["result"] = work(*args)
        except BaseException as exc:  # noqa: BLE001 - raised again in the caller's thread
            outcome["error"] = exc

    thread = threading.Thread(target=target, name=name, daemon=True)
    thread.start()
    thread.join()
    if "error" in outcome:
        raise outcome["error"]  # type: ignore[misc]
    return outcome["result"]  # type: ignore[return-value]
