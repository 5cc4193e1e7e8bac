"""Database blips on PostgreSQL: dropped connections, then the database away for a minute.

A real server and two workers on a throwaway PostgreSQL cluster; two gridworld hybrid-blocker runs,
each overseen by its own scripted person through the API. Then:
- blips: every connection of the app ended by the server (`pg_terminate_backend`) `--blips`
  times, `--gap-s` apart;
- outage: PostgreSQL stopped for `--outage-s` seconds, then started again.
Targets (issue 16): 0 runs failed, 0 labels lost (acknowledged = stored), and each person's next
proposal <= 5 s after the database is back (before: both runs `failed` after the blips; workers
crash-looped and the next proposal came ~23 s after a 17 s outage). The test with a shorter
outage is tests/app/test_db.py.

    PYTHONPATH=. .venv/bin/python benchmarks/db_outage.py [--outage-s 60] [--blips 3] [--gap-s 3]
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import tempfile
import time
from pathlib import Path

# The test tooling (`tests.support`) is imported from the checkout, not an installed package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.core.db import upgrade_database  # noqa: E402
from tests.support.factories import wait_for  # noqa: E402
from tests.support.postgres import PostgresServer  # noqa: E402
from tests.support.servers import LiveServer  # noqa: E402
from tests.support.study import Study  # noqa: E402

PHASES = {"random_episodes": 3, "mpc_episodes": 2, "pg_episodes": 3}


def measure(tmp: Path, outage_s: float, blips: int, gap_s: float, handover: int) -> dict:
    postgres = PostgresServer().start()
    try:
        url = postgres.new_database()
        upgrade_database(url)
        server = LiveServer(tmp, database_url=url)
        server.start_server()
        try:
            server.start_workers(2)
            study = Study(server)
            runs = [{"env": "gridworld", "condition": "hybrid-blocker", "seed": seed,
                     "handover": handover, **PHASES} for seed in range(2)]  # fmt: skip
            study.start(runs)
            labels = lambda: sum(map(len, study.acknowledged.values()))  # noqa: E731
            wait_for(lambda: labels() >= 5, 300, what="5 labels")
            ended = []
            for _ in range(blips):
                ended.append(postgres.terminate_connections(url))
                time.sleep(gap_s)
            active_after_blips = len(study.holders())
            before_outage = labels()
            postgres.pause()
            time.sleep(outage_s)
            postgres.resume()
            back = time.perf_counter()
            active_after_outage = len(study.holders())
            study.wait(900)
            report = study.check()
            alive = [worker.poll() is None for worker in server.workers]
        finally:
            server.stop()
    finally:
        postgres.stop()
    next_after = [
        round(min((t for t in seen if t > back), default=float("nan")) - back, 2)
        for seen in study.visible.values()
    ]
    return {
        "connections_ended_per_blip": ended,
        "runs_active_after_blips": active_after_blips,
        "labels_before_outage": before_outage,
        "runs_active_after_outage": active_after_outage,
        "outage_s": outage_s,
        "next_proposal_after_back_s": next_after,
        "workers_alive": alive,
        "runs_failed": report["runs"] - report["finished"],
        **{k: report[k] for k in ("runs", "finished", "labels_acknowledged", "human_labels_stored",
                                  "labels_lost", "labels_duplicated", "errors")},
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--outage-s", type=float, default=60.0)
    parser.add_argument("--blips", type=int, default=3)
    parser.add_argument("--gap-s", type=float, default=3.0)
    parser.add_argument("--handover", type=int, default=120)
    args = parser.parse_args()
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # a timeout still stops the servers
    with tempfile.TemporaryDirectory(prefix="overseer-outage-") as tmp:
        result = measure(Path(tmp), args.outage_s, args.blips, args.gap_s, args.handover)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
