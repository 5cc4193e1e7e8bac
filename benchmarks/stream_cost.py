"""What one live stream costs early and late in a run: bytes sent and server CPU per 10 s.

Starts a real server on a temporary SQLite file. For each history length (10 and 100 000 stored
episodes), it opens one stream on the run and, as a busy worker would, appends an episode every
20 ms (and signals it) for `--seconds`; it reports the bytes the stream received and the server
process's CPU over that time. Before streams were change-only, one stream at about 18 000
episodes sent 2.9 MB per 10 s and used 70% of a core.

    PYTHONPATH=. .venv/bin/python benchmarks/stream_cost.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

# The test tooling (`tests.support`) is imported from the checkout, not an installed package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.core.db import upgrade_database, write_session  # noqa: E402
from app.core.notify import notify_run  # noqa: E402
from app.models import EpisodeMetric, Run  # noqa: E402
from tests.support.measure import cpu_seconds  # noqa: E402
from tests.support.servers import LiveServer  # noqa: E402
from tests.support.streams import StreamReader  # noqa: E402


def add_run(url: str, total: int) -> int:
    with write_session(url) as session:
        run = Run(
            env="gridworld", condition="hybrid-blocker", seed=0, config={},
            total_episodes=total, handover=1000, created_by="benchmark", status="running",
        )  # fmt: skip
        session.add(run)
        session.flush()
        return run.id


def add_episodes(url: str, run_id: int, first: int, last: int) -> None:
    with write_session(url) as session:
        session.add_all(
            EpisodeMetric(
                run_id=run_id, episode=e, phase="pg", return_=0.0,
                eval_return=float(e % 7) if e % 5 == 0 else None, catastrophe=e % 50 == 0,
                cumulative_catastrophes=e // 50, human_labels=1000, blocker_decisions=e * 10,
                eval_catastrophes=0,
            )
            for e in range(first, last + 1)
        )  # fmt: skip
        run = session.get(Run, run_id)
        run.episode, run.catastrophes, run.blocker_decisions = last, last // 50, last * 10


def measure(server: LiveServer, history: int, seconds: float) -> dict[str, float]:
    run_id = add_run(server.db_url, total=history + 100_000)
    add_episodes(server.db_url, run_id, 1, history)
    reader = StreamReader(server.url, server.token, run_id)
    reader.start()
    reader.opened.wait(30)
    time.sleep(1.5)
    assert server.server is not None
    bytes_before, cpu_before = reader.bytes, cpu_seconds(server.server.pid)
    episode, started = history, time.monotonic()
    while time.monotonic() - started < seconds:
        episode += 1
        add_episodes(server.db_url, run_id, episode, episode)
        notify_run(server.db_url, run_id)
        time.sleep(0.02)
    elapsed = time.monotonic() - started
    sent = reader.bytes - bytes_before
    cpu = cpu_seconds(server.server.pid) - cpu_before
    reader.close()
    return {
        "history_episodes": history,
        "episodes_added": episode - history,
        "bytes_per_10s": round(sent * 10 / elapsed),
        "messages": len(reader.events),
        "server_core": round(cpu / elapsed, 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        server = LiveServer(Path(tmp))
        upgrade_database(server.db_url)
        server.start_server()
        try:
            results = [measure(server, history, args.seconds) for history in (10, 100_000)]
        finally:
            server.stop()
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
