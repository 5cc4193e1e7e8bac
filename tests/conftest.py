"""Test-wide settings: one torch thread, since the 2-core machine runs servers beside the tests."""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402
import torch  # noqa: E402

from tests.support.postgres import PEAKS, PEAKS_KEY  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="session", autouse=True)
def sb3_logs_in_the_sessions_folder(tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    """Stable-Baselines3's `learn` makes a folder of its own in /tmp on every call unless told
    where (`SB3_LOGDIR`); the tests' and the examples' (their subprocesses inherit it) go to this
    session's temporary folder instead of accumulating in /tmp."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("SB3_LOGDIR", str(tmp_path_factory.mktemp("sb3")))
        yield


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error) -> None:  # noqa: ANN001 - xdist's node
    """Collects each xdist worker's peak PostgreSQL connections."""
    peak = getattr(node, "workeroutput", {}).get(PEAKS_KEY)
    if peak is not None:
        node.config.stash.setdefault(PEAKS, []).append(peak)


def pytest_terminal_summary(terminalreporter, config: pytest.Config) -> None:  # noqa: ANN001
    """Reports the most PostgreSQL connections open at once in any test process's cluster (each
    process has its own), so a leak of pools shows as a number, not as a crash at 300."""
    peaks = config.stash.get(PEAKS, [])
    if peaks:
        terminalreporter.write_line(
            f"peak PostgreSQL connections: {max(peaks)} (per test process: {sorted(peaks)})"
        )
