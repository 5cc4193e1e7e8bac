"""100 open run pages on one server while 5 scripted people oversee 5 runs through the API.

Starts a real server on a temporary SQLite file and queues 5 gridworld hybrid-blocker runs. Opens
100 live streams (20 per run, from a separate process, each signed in as a browser is) and
measures the server's CPU over 10 s while they are idle (no worker yet). Then starts 5 workers
and 5 scripted people (`app.worker.replay`, one process each) and, while they decide, probes
`/healthz` every 20 ms. Prints the idle CPU, every stream's fate, `/healthz` p50/p99, the
decision round trip p50/p99 over all 5 people (proposal visible -> decision stored -> next
proposal visible) and the errors.

    PYTHONPATH=. .venv/bin/python benchmarks/streams.py [--streams 100] [--people 5] [--labels 200]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

# The test tooling (`tests.support`) is imported from the checkout, not an installed package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.core.db import upgrade_database  # noqa: E402
from tests.support.measure import cpu_seconds, percentiles  # noqa: E402
from tests.support.servers import LiveServer  # noqa: E402
from tests.support.streams import StreamReader  # noqa: E402

TARGET_P99_MS = 50.0
TARGET_IDLE_CORE = 0.25


def pages(url: str, token: str, run_ids: list[int], per_run: int, opened, stop, results) -> None:  # noqa: ANN001
    """The browsers: `per_run` streams on each run, until `stop`; reports each stream's fate."""
    readers = [StreamReader(url, token, run_id) for run_id in run_ids for _ in range(per_run)]
    for reader in readers:
        reader.start()
    for reader in readers:
        reader.opened.wait(60)
    opened.set()
    stop.wait()
    results.put(
        [
            {
                "status": r.status,
                "error": repr(r.error) if r.error else None,
                "messages": len(r.events),
                "done": any(name == "done" for name, _ in r.events),
                "alive": r.is_alive(),
                "bytes": r.bytes,
            }
            for r in readers
        ]
    )
    for reader in readers:
        reader.close()


def person(url: str, token: str, run_id: int, labels: int, results) -> None:  # noqa: ANN001
    """One scripted person answering one run; reports the times each proposal became visible."""
    from app.worker.replay import replay

    visible: list[float] = []
    try:
        replay(
            url, token, run_id, max_labels=labels,
            on_decided=lambda _id, seen, _stored: visible.append(seen),
        )  # fmt: skip
        results.put((run_id, visible, None))
    except Exception as exc:  # noqa: BLE001 - reported as an error
        results.put((run_id, visible, repr(exc)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--streams", type=int, default=100)
    parser.add_argument("--people", type=int, default=5)
    parser.add_argument("--labels", type=int, default=200, help="decisions per person")
    parser.add_argument("--idle-s", type=float, default=10.0)
    args = parser.parse_args()
    ctx = mp.get_context("spawn")

    with tempfile.TemporaryDirectory() as tmp:
        server = LiveServer(Path(tmp))
        upgrade_database(server.db_url)
        server.start_server()
        assert server.server is not None
        try:
            with server.client() as http:
                run_ids = [
                    http.post(
                        "/api/runs",
                        json={"env": "gridworld", "condition": "hybrid-blocker", "seed": i,
                              "handover": args.labels + 50, "mpc_episodes": 0, "pg_episodes": 0},
                    ).json()["id"]
                    for i in range(args.people)
                ]  # fmt: skip
            opened, stop, page_results = ctx.Event(), ctx.Event(), ctx.Queue()
            browsers = ctx.Process(
                target=pages,
                args=(server.url, server.token, run_ids, args.streams // args.people,
                      opened, stop, page_results),
            )  # fmt: skip
            browsers.start()
            opened.wait(120)
            time.sleep(2.0)  # every stream has had its first message

            # ---- idle: every stream open, nothing changes ----
            before = cpu_seconds(server.server.pid)
            time.sleep(args.idle_s)
            idle_core = (cpu_seconds(server.server.pid) - before) / args.idle_s

            # ---- busy: 5 workers, 5 people deciding, /healthz probed ----
            for _ in range(args.people):
                server.start_worker()
            person_results = ctx.Queue()
            people = [
                ctx.Process(
                    target=person,
                    args=(
                        server.url,
                        server.token_of(f"person-{run_id}"),
                        run_id,
                        args.labels,
                        person_results,
                    ),
                )
                for run_id in run_ids
            ]
            for p in people:
                p.start()
            healthz, healthz_errors = [], 0
            busy_before, busy_started = cpu_seconds(server.server.pid), time.monotonic()
            with httpx.Client(base_url=server.url, timeout=10) as probe:
                while any(p.is_alive() for p in people):
                    started = time.perf_counter()
                    try:
                        ok = probe.get("/healthz").status_code == 200
                    except httpx.TransportError:
                        ok = False
                    healthz.append((time.perf_counter() - started) * 1000.0)
                    healthz_errors += not ok
                    time.sleep(0.02)
            busy_core = (cpu_seconds(server.server.pid) - busy_before) / (
                time.monotonic() - busy_started
            )
            round_trips, person_errors = [], []
            for _ in people:
                run_id, visible, error = person_results.get(timeout=60)
                round_trips += list(np.diff(visible) * 1000.0)
                if error:
                    person_errors.append(f"run {run_id}: {error}")
            stop.set()
            streams = page_results.get(timeout=60)
            browsers.join(30)
        finally:
            server.stop()

    not_ok = [s for s in streams if s["status"] != 200 or s["error"]]
    report = {
        "streams": {
            "asked": args.streams,
            "opened_200": sum(s["status"] == 200 for s in streams),
            "errors": len(not_ok),
            "first_errors": not_ok[:3],
            "still_open_or_done": sum(s["alive"] or s["done"] for s in streams),
            "messages_median": float(np.median([s["messages"] for s in streams])),
        },
        "server_core_idle_streams": round(idle_core, 4),
        "server_core_busy": round(busy_core, 3),
        "healthz": {**percentiles(healthz), "errors": healthz_errors},
        "decision_round_trip": {**percentiles(round_trips), "errors": person_errors},
        "targets": {
            "healthz_p99_ms": TARGET_P99_MS,
            "round_trip_p99_ms": TARGET_P99_MS,
            "idle_core": TARGET_IDLE_CORE,
        },
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
