"""Many people, many runs, many workers, on SQLite and on PostgreSQL.

Two measurements per engine, each on a fresh server:
- chaos: W workers, R gridworld hybrid-blocker runs (each overseen by its own scripted person
  through the API), K workers holding runs killed with -9 mid-run (each replaced): every run must
  finish exactly once, 0 labels lost or duplicated, no run held by two workers (lease history).
- load: R' runs overseen at once by R' people (a process each), W workers, nobody killed: the
  decision round trip (decision posted -> the run's next proposal visible through the API) p50/p99
  over every decision, and errors. Every label of a load run falls in its random-exploration phase
  (the handover comes before the model is fitted), so a round trip is the system's, not a fit's.

    PYTHONPATH=. .venv/bin/python benchmarks/many_workers.py [--engines sqlite postgresql]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

# The test tooling (`tests.support`) is imported from the checkout, not an installed package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.core.db import upgrade_database  # noqa: E402
from tests.support.measure import cpu_seconds, percentiles  # noqa: E402
from tests.support.postgres import PostgresServer  # noqa: E402
from tests.support.servers import LiveServer  # noqa: E402
from tests.support.study import Study  # noqa: E402

PHASES = {"random_episodes": 3, "mpc_episodes": 2, "pg_episodes": 5}
EXPLORATION_ONLY = {"random_episodes": 200, "mpc_episodes": 0, "pg_episodes": 0}


def _server(tmp: Path, engine: str, postgres: PostgresServer | None) -> LiveServer:
    tmp.mkdir(parents=True, exist_ok=True)
    url = postgres.new_database() if engine == "postgresql" else None
    server = LiveServer(tmp, database_url=url)
    upgrade_database(server.db_url)
    server.start_server()
    return server


def _runs(n: int, handover: int, phases: dict[str, int] = PHASES) -> list[dict]:
    return [
        {"env": "gridworld", "condition": "hybrid-blocker", "seed": s, "handover": handover,
         **phases}
        for s in range(n)
    ]  # fmt: skip


def chaos(tmp: Path, engine: str, postgres, workers: int, runs: int, kills: int) -> dict:  # noqa: ANN001
    server = _server(tmp, engine, postgres)
    try:
        server.start_workers(workers)
        study = Study(server)
        started = time.perf_counter()
        study.start(_runs(runs, handover=60))
        killed = []
        for k in range(kills):
            target = (k + 1) * runs * 60 // (kills + 2)
            while sum(map(len, study.acknowledged.values())) < target:
                time.sleep(0.05)
            pid = study.kill_holder_of_a_run()
            killed.append(pid)
            server.start_workers(1, wait_s=None)
        study.wait(900)
        report = study.check()
        return {"seconds": round(time.perf_counter() - started, 1), "killed": killed, **report}
    finally:
        server.stop()


def _machine_busy_s() -> float:
    """CPU seconds all cores have spent not idle since boot (/proc/stat)."""
    with open("/proc/stat") as f:
        fields = [int(x) for x in f.readline().split()[1:]]
    idle = fields[3] + fields[4]  # idle, iowait
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def load(tmp: Path, engine: str, postgres, workers: int, runs: int, labels: int) -> dict:  # noqa: ANN001
    server = _server(tmp, engine, postgres)
    try:
        started = server.start_workers(workers)
        pids = {"server": [server.server.pid], "workers": [w.pid for w in started]}
        study = Study(server)
        cpu_before = {name: sum(map(cpu_seconds, group)) for name, group in pids.items()}
        machine_before = _machine_busy_s()
        study.start(_runs(runs, labels, EXPLORATION_ONLY), processes=True)
        study.wait(900)
        cpu = {name: sum(map(cpu_seconds, pids[name])) - cpu_before[name] for name in pids}
        cpu["machine"] = _machine_busy_s() - machine_before
        report = study.check()
        trips = percentiles(study.round_trips_ms)
        return {
            # Where the cores went, per decision: the server, the workers, and the whole machine
            # (the people's processes and anything else running are the rest).
            "cpu_ms_per_decision": {
                name: round(seconds * 1000 / max(trips["n"], 1), 2) for name, seconds in cpu.items()
            },
            "round_trips": trips["n"],
            "p50_ms": trips["p50_ms"],
            "p99_ms": trips["p99_ms"],
            "errors": report["errors"],
            "finished": report["finished"],
            "labels_lost": report["labels_lost"],
        }
    finally:
        server.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--engines", nargs="+", default=["sqlite", "postgresql"])
    parser.add_argument("--workers", type=int, default=4)
    parser.add_argument("--runs", type=int, default=12, help="runs of the chaos measurement")
    parser.add_argument("--kills", type=int, default=2)
    parser.add_argument("--load-runs", type=int, default=10)
    parser.add_argument("--load-labels", type=int, default=200, help="human labels per load run")
    parser.add_argument("--skip", choices=("chaos", "load"), help="leave one measurement out")
    args = parser.parse_args()
    postgres = PostgresServer().start() if "postgresql" in args.engines else None
    results = {}
    try:
        for engine in args.engines:
            with tempfile.TemporaryDirectory() as tmp:
                if args.skip != "chaos":
                    results[f"{engine} chaos"] = chaos(
                        Path(tmp) / "chaos", engine, postgres, args.workers, args.runs, args.kills
                    )
                    print(json.dumps({f"{engine} chaos": results[f"{engine} chaos"]}), flush=True)
                if args.skip != "load":
                    results[f"{engine} load"] = load(
                        Path(tmp) / "load", engine, postgres, args.workers, args.load_runs,
                        args.load_labels,
                    )  # fmt: skip
                    print(json.dumps({f"{engine} load": results[f"{engine} load"]}), flush=True)
    finally:
        if postgres is not None:
            postgres.stop()
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
