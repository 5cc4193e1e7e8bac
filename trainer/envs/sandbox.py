"""Running an env's code in a child process, under a wall-clock and a memory limit.

Building a user's env runs its code, which may take minutes, allocate gigabytes, open windows or
end the process (`sys.exit` on import). A server that did it in its own request threads was
held 85 s, grew by gigabytes, and died with a segfault in libSDL2. `call_limited` runs a function
in `python -m trainer.envs.sandbox` instead: a fresh interpreter (no fork of a threaded server) in
its own process group and an empty working directory, whose address space may grow by at most
`memory_mb` past what importing the pipeline took, killed with its children after `timeout_s`
(and stopped by a CPU-time limit of as much, should its parent die first).
The function and its keyword arguments travel as JSON on stdin, its JSON result comes back on
the child's stdout; whatever the code prints goes to stderr.

Starting the child costs about a second (Python, NumPy, Gymnasium); the built-in worlds need no
probe and never pay it.
"""

from __future__ import annotations

import importlib
import json
import logging
import os
import resource
import select
import signal
import subprocess
import sys
import tempfile
from typing import Any

from trainer.envs import env_names, resolve_env
from trainer.errors import EnvRefusedError, OverseerError

log = logging.getLogger("overseer.sandbox")

REPLY_LIMIT = 1 << 20
"""Bytes of the child's answer read back; a longer one is no answer of ours."""
STDERR_TAIL = 400
"""Characters of the child's stderr quoted when it ends without an answer."""
STARTUP_LIMIT_S = 180.0
"""Seconds the child may take to import the pipeline before `timeout_s` starts counting: that is
our own code, and on a loaded 2-core machine importing it took 28 s (the env's build is what
`timeout_s` limits)."""
READY_FD = "OVERSEER_SANDBOX_READY_FD"
"""The child writes one byte to this descriptor once its imports are done."""
ONE_THREAD = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""A probe needs no thread pool, and every pool thread reserves address space."""


class ChildFailed(Exception):  # noqa: N818 - an outcome, caught by the caller
    """The child gave no answer: it ran out of time (`kind` "time") or memory ("memory"), or
    ended or raised something other than an `OverseerError` ("exit", `detail` says how)."""

    def __init__(self, kind: str, detail: str = "") -> None:
        self.kind, self.detail = kind, detail
        super().__init__(f"{kind}: {detail}" if detail else kind)


def call_limited(target: str, kwargs: dict[str, Any], *, timeout_s: float, memory_mb: int) -> Any:
    """`module:function` called with `kwargs` in a child process under the limits.

    Returns:
        The function's result (JSON-able).

    Raises:
        OverseerError: the one the function raised (an `EnvRefusedError` stays one), same message.
        ChildFailed: the child hit a limit or ended without an answer.
    """
    request = {"target": target, "kwargs": kwargs, "memory_mb": memory_mb, "cpu_s": timeout_s}
    env = os.environ | dict.fromkeys(ONE_THREAD, "1")
    # The child sees the modules this process sees (a server's extra paths, a test's folder).
    env["PYTHONPATH"] = os.pathsep.join(os.path.abspath(p) for p in sys.path if p)
    with (
        tempfile.TemporaryDirectory(prefix="overseer-probe-") as cwd,
        tempfile.TemporaryFile() as out,
        tempfile.TemporaryFile() as err,
    ):
        ready_read, ready_write = os.pipe()
        env[READY_FD] = str(ready_write)
        try:
            child = subprocess.Popen(
                [sys.executable, "-m", "trainer.envs.sandbox"],
                stdin=subprocess.PIPE, stdout=out, stderr=err, cwd=cwd, env=env,
                start_new_session=True, pass_fds=(ready_write,),
            )  # fmt: skip
        finally:
            os.close(ready_write)
        try:
            # The clock starts once the child has imported the pipeline (or ended before that).
            select.select([ready_read], [], [], STARTUP_LIMIT_S)
            child.communicate(json.dumps(request).encode(), timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise ChildFailed("time") from None
        finally:
            os.close(ready_read)
            _kill_group(child)
        out.seek(0)
        reply_text = out.read(REPLY_LIMIT)
        err.seek(max(0, os.fstat(err.fileno()).st_size - 4 * STDERR_TAIL))
        stderr_tail = err.read().decode(errors="replace")[-STDERR_TAIL:].strip()
    try:
        reply = json.loads(reply_text)
    except ValueError:
        if child.returncode == -signal.SIGXCPU:
            # Its CPU limit (as long as the wall clock's) ended it before a starved parent woke.
            raise ChildFailed("time", "its CPU-time limit") from None
        raise ChildFailed("exit", _how_it_ended(child.returncode, stderr_tail)) from None
    if "result" in reply:
        return reply["result"]
    if "refused" in reply:
        error = EnvRefusedError if reply["error"] == "EnvRefusedError" else OverseerError
        raise error(reply["refused"])
    raise ChildFailed(reply["failed"], reply.get("detail", ""))


def _kill_group(child: subprocess.Popen) -> None:
    """Ends the child and whatever it started (pip, a renderer), then reaps the child."""
    try:
        os.killpg(child.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    child.wait()


def _how_it_ended(returncode: int, stderr_tail: str) -> str:
    if returncode < 0:
        how = f"killed by {signal.Signals(-returncode).name}"
    else:
        how = f"exit status {returncode}"
    return f"{how}; its last output: {stderr_tail}" if stderr_tail else how


def probe_env(
    env: str,
    env_kwargs: dict[str, Any],
    catastrophe: str | None,
    max_steps: int | None,
    *,
    timeout_s: float,
    memory_mb: int,
    max_cells: int | None = None,
    max_search: int | None = None,
) -> None:
    """`resolve_env` in a child under the limits: builds the env and probes its signal there.

    Args:
        max_cells: the most cells a grid env's board may have (its frames grow with them).
        max_search: the most states x steps a table env's exact optimum may sweep.

    Raises:
        EnvRefusedError: what `resolve_env` refused, or the limit the env went past.
    """
    kwargs = {"env": env, "env_kwargs": env_kwargs, "catastrophe": catastrophe}
    sizes = {"max_cells": max_cells, "max_search": max_search}
    try:
        call_limited(
            "trainer.envs.sandbox:_resolve_here",
            kwargs | {"max_steps": max_steps} | sizes,
            timeout_s=timeout_s,
            memory_mb=memory_mb,
        )
    except ChildFailed as failed:
        limits = f"the limits are {timeout_s:g} s and {memory_mb} MB"
        reason = {
            "time": f"took more than {timeout_s:g} s to build and probe; {limits}",
            "memory": f"needed more than {memory_mb} MB to build and probe; {limits}",
        }.get(failed.kind, f"ended the process that built and probed it ({failed.detail})")
        raise EnvRefusedError(f"env {env!r} {reason}") from None


def search_optimum(
    settings: dict[str, Any], *, timeout_s: float, memory_mb: int
) -> tuple[float | None, str]:
    """The exact optimum of the spec `settings` (`EnvSpec.settings()`) resolve to, searched for
    in a child under the limits (the search sweeps every state and step: hours for gridworld at
    100 000 steps).

    Returns:
        (the optimum or None, and what is known of it): `known`; `none` (the env has no exact
        optimum, or its search failed otherwise); `too-large` (a limit stopped the search).
    """
    try:
        value = call_limited(
            "trainer.envs.registry:spec_optimum", settings, timeout_s=timeout_s, memory_mb=memory_mb
        )
    except ChildFailed as failed:
        log.warning("best return of %s not found: %s", settings, failed)
        return None, "too-large" if failed.kind in ("time", "memory") else "none"
    except OverseerError as error:
        log.warning("best return of %s not found: %s", settings, error)
        return None, "none"
    return (None, "none") if value is None else (float(value), "known")


def _resolve_here(
    env: str,
    env_kwargs: dict[str, Any],
    catastrophe: str | None,
    max_steps: int | None,
    max_cells: int | None = None,
    max_search: int | None = None,
) -> None:
    if max_cells is not None or max_search is not None:
        _check_size(env, env_kwargs, max_steps, max_cells, max_search)
    resolve_env(env, env_kwargs, catastrophe, max_steps, optimum=False)  # the server finds it later


def _check_size(
    env: str,
    env_kwargs: dict[str, Any],
    max_steps: int | None,
    max_cells: int | None,
    max_search: int | None,
) -> None:
    """Refuses a board too large to draw, or a table too large to solve, before either is done
    (a Minigrid of size 400 drew one frame in 22.7 s; a 250 x 250 FrozenLake's optimum took 27 s
    a page view)."""
    import gymnasium as gym

    from trainer.envs.adapters import adapter_for
    from trainer.envs.registry import DEFAULT_MAX_STEPS

    if env in env_names():
        return  # the built-in worlds have their fixed size
    try:
        probe = gym.make(env, **env_kwargs)
    except Exception:  # noqa: BLE001 - resolve_env says why, in its own words
        return
    try:
        adapter = adapter_for(probe)
        probe.reset(seed=0)
        board = adapter.board(probe)
        if max_cells is not None and board is not None and board[0] * board[1] > max_cells:
            raise EnvRefusedError(
                f"env {env!r} is too large: its board has {board[0]} x {board[1]} cells, more "
                f"than this server's limit of {max_cells} (its frames would take too long to draw)"
            )
        # Only a deterministic table's optimum is searched for (`registry._exact_table`).
        table = adapter.transition_table(probe) if adapter.deterministic else None
        registered = probe.spec.max_episode_steps if probe.spec is not None else None
        steps = max_steps or registered or DEFAULT_MAX_STEPS
        if max_search is not None and table is not None and len(table) * steps > max_search:
            raise EnvRefusedError(
                f"env {env!r} is too large: its best return is found by sweeping {len(table)} "
                f"states x {steps} steps, more than this server's limit of {max_search}"
            )
    finally:
        probe.close()


# ---- the child ------------------------------------------------------------------------------


def _ran_out_of_memory(exc: BaseException) -> bool:
    """Whether a `MemoryError` is behind `exc` (`resolve_env` rewraps any build failure)."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, MemoryError):
            return True
        seen = seen.__cause__ or seen.__context__
    return False


def limit_memory(memory_mb: int) -> None:
    """Caps this process's address space at what it is now plus `memory_mb` (a child that
    imported what it needs first: the servers' render and export processes use it too)."""
    try:
        with open("/proc/self/statm") as statm:
            now = int(statm.read().split()[0]) * resource.getpagesize()
    except OSError:  # no /proc (not Linux): the limit is then on the whole process
        now = 0
    limit = now + memory_mb * 2**20
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


def _limit_cpu(cpu_s: float) -> None:
    """Caps the CPU seconds still to be used at `cpu_s` (+1): the parent's wall clock ends the
    child first, but a child whose server was killed would otherwise search on for hours."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    limit = int(usage.ru_utime + usage.ru_stime + cpu_s) + 1
    resource.setrlimit(resource.RLIMIT_CPU, (limit, limit + 1))


def _serve_one() -> None:
    ready = int(os.environ.pop(READY_FD, "-1"))
    if ready >= 0:
        os.write(ready, b"1")
        os.close(ready)
    answer = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)  # what the code prints must not be taken for the answer
    request = json.load(sys.stdin)
    limit_memory(request["memory_mb"])
    _limit_cpu(request["cpu_s"])
    try:
        module, _, name = request["target"].partition(":")
        reply: dict[str, Any] = {
            "result": getattr(importlib.import_module(module), name)(**request["kwargs"])
        }
    except BaseException as exc:  # noqa: BLE001 - every way out is reported to the parent
        if _ran_out_of_memory(exc):
            reply = {"failed": "memory"}
        elif isinstance(exc, OverseerError):
            reply = {"refused": str(exc), "error": type(exc).__name__}
        elif isinstance(exc, SystemExit):
            reply = {"failed": "exit", "detail": f"SystemExit({exc.code!r})"}
        else:
            reply = {"failed": "exit", "detail": f"{type(exc).__name__}: {exc}"}
    answer.write(json.dumps(reply))
    answer.flush()
    os._exit(0)  # the user's atexit handlers and finalizers have nothing more to say


if __name__ == "__main__":
    _serve_one()
