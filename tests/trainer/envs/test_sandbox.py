"""The sandbox: a function runs in a child process, and every way it can end comes back."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from tests.support.polling import wait_for
from trainer.envs import resolve_env
from trainer.envs.sandbox import ChildFailed, call_limited, probe_env
from trainer.errors import EnvRefusedError

LIMITS = {"timeout_s": 20.0, "memory_mb": 256}


def running(pid: int) -> bool:
    """Whether the process is alive (a zombie waiting for its reaper is not)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rpartition(")")[2].split()[0] != "Z"


def test_the_answer_comes_back_whatever_the_code_prints() -> None:
    assert call_limited("sandbox_targets:noisy_double", {"value": 21}, **LIMITS) == 42


def test_an_overseer_error_comes_back_as_itself() -> None:
    with pytest.raises(EnvRefusedError) as caught:
        call_limited("sandbox_targets:refuse", {"message": "no lava here"}, **LIMITS)
    assert str(caught.value) == "no lava here"


def test_more_memory_than_the_limit_is_a_memory_failure() -> None:
    with pytest.raises(ChildFailed) as caught:
        call_limited("sandbox_targets:allocate", {"n_bytes": 512 * 2**20}, **LIMITS)
    assert (caught.value.kind, caught.value.detail) == ("memory", "")
    assert call_limited("sandbox_targets:allocate", {"n_bytes": 64 * 2**20}, **LIMITS) == 2**26


def test_a_child_past_its_time_is_killed_with_what_it_started(tmp_path: Path) -> None:
    pid_file = tmp_path / "pid"
    command = ["sh", "-c", f"echo $$ > {pid_file}; exec sleep 60"]
    start = time.perf_counter()
    with pytest.raises(ChildFailed) as caught:
        call_limited("subprocess:run", {"args": command}, timeout_s=2.0, memory_mb=256)
    assert caught.value.kind == "time"
    assert time.perf_counter() - start < 5
    # SIGKILL lands when the process is next scheduled: on a loaded machine, after killpg returns.
    pid = int(pid_file.read_text())
    wait_for(lambda: not running(pid), timeout=2.0, what="the killed grandchild to end")


def test_a_child_stopped_by_its_cpu_limit_ran_out_of_time() -> None:
    """The CI run of stop 32: a niced worker beside busy processes woke after its search's child
    had been killed by SIGXCPU, so its wall clock never ran out, and the run's optimum read as
    "none" where it is "too-large"."""
    with pytest.raises(ChildFailed) as caught:
        call_limited("sandbox_targets:spin_past_cpu_limit", {}, **LIMITS)
    assert (caught.value.kind, caught.value.detail) == ("time", "its CPU-time limit")


@pytest.mark.parametrize(
    ("target", "kwargs", "detail"),
    [
        ("sandbox_targets:exit_with", {"status": 3}, "SystemExit(3)"),
        ("sandbox_targets:vanish", {"status": 7}, "exit status 7; its last output: going"),
        ("sandbox_targets:segfault", {}, "killed by SIGSEGV"),
        ("sandbox_targets:sleep", {"second": 1}, "TypeError: sleep() got an unexpected keyword "
         "argument 'second'"),
    ],
)  # fmt: skip
def test_a_child_that_ends_without_an_answer_says_how(
    target: str, kwargs: dict, detail: str
) -> None:
    with pytest.raises(ChildFailed) as caught:
        call_limited(target, kwargs, **LIMITS)
    assert (caught.value.kind, caught.value.detail) == ("exit", detail)


def test_the_child_works_in_a_folder_of_its_own_that_is_removed() -> None:
    where = call_limited("sandbox_targets:where", {}, **LIMITS)
    assert Path(where).name.startswith("overseer-probe-")
    assert where != os.getcwd()
    assert not Path(where).exists()


def test_probe_refuses_as_resolve_env_does() -> None:
    settings = ("FrozenLake8x8-v1", {"is_slippery": False}, None, None)
    with pytest.raises(EnvRefusedError) as here:
        resolve_env(*settings)
    with pytest.raises(EnvRefusedError) as there:
        probe_env(*settings, timeout_s=20.0, memory_mb=1024)
    assert str(there.value) == str(here.value)
    probe_env("FrozenLake8x8-v1", {"is_slippery": False}, "terminated-without-reward", 80,
              timeout_s=20.0, memory_mb=1024)  # fmt: skip


def test_probe_names_the_limit_an_env_went_past() -> None:
    with pytest.raises(EnvRefusedError) as caught:
        probe_env("sandbox_targets:targets/Slow-v0", {}, None, None, timeout_s=1, memory_mb=256)
    assert str(caught.value) == (
        "env 'sandbox_targets:targets/Slow-v0' took more than 1 s to build and probe; the limits "
        "are 1 s and 256 MB"
    )
