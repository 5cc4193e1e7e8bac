"""Functions for the sandbox's tests to run in its child process (`sandbox_targets:NAME`)."""

from __future__ import annotations

import ctypes
import os
import sys
import time

import gymnasium as gym

from trainer.errors import EnvRefusedError


class Slow(gym.Env):
    """An env that takes a minute to build."""

    def __init__(self) -> None:
        time.sleep(60)


gym.register("targets/Slow-v0", entry_point=Slow)


def noisy_double(value: int) -> int:
    """Prints on stdout, as an env may, and answers."""
    print("loading textures...")
    os.write(1, b"more noise\n")
    return 2 * value


def allocate(n_bytes: int) -> int:
    return len(bytearray(n_bytes))


def sleep(seconds: float) -> None:
    time.sleep(seconds)


def exit_with(status: int) -> None:
    sys.exit(status)


def vanish(status: int) -> None:
    print("going", file=sys.stderr)
    os._exit(status)


def segfault() -> None:
    ctypes.string_at(0)


def refuse(message: str) -> None:
    raise EnvRefusedError(message)


def where() -> str:
    return os.getcwd()


def spin_past_cpu_limit() -> None:
    """Burns CPU past the sandbox's own CPU limit, lowered to its least (one second more than
    used): what that limit does to a search whose parent is starved of the CPU (a niced worker on
    a loaded machine) and so never sees its wall clock run out."""
    from trainer.envs.sandbox import _limit_cpu

    _limit_cpu(0.0)
    while True:
        pass
