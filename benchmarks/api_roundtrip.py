"""Decision round trip through the API with the scripted human, and a trivial endpoint beside it.

Starts a real server and worker on a temporary SQLite file, runs one gridworld hybrid-blocker run at
the paper's phase lengths with a shortened handover, and answers its proposals with
`app.worker.replay`:
round trip = proposal visible -> decision stored -> next proposal visible. Then times GET /healthz
(a trivial FastAPI endpoint) on the same server. Prints p50/p99 and each p99 over the 50 ms target.

    PYTHONPATH=. .venv/bin/python benchmarks/api_roundtrip.py [--labels 500]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# The test tooling (`tests.support`) is imported from the checkout, not an installed package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.core.db import upgrade_database  # noqa: E402
from app.worker.replay import replay  # noqa: E402
from tests.support.measure import cpu_seconds, percentiles  # noqa: E402
from tests.support.servers import LiveServer  # noqa: E402

TARGET_P99_MS = 50.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--labels", type=int, default=500, help="human labels (the handover)")
    parser.add_argument("--trivial", type=int, default=1000, help="GET /healthz requests")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        server = LiveServer(Path(tmp))
        upgrade_database(server.db_url)
        server.start_server()
        worker = server.start_worker()
        try:
            with server.client() as http:
                run = http.post(
                    "/api/runs",
                    json={"env": "gridworld", "condition": "hybrid-blocker", "seed": 0,
                          "handover": args.labels, "mpc_episodes": 0, "pg_episodes": 0},
                ).json()  # fmt: skip
                visible: list[float] = []
                cpu: list[tuple[float, float]] = []  # (server, worker) CPU s at each decision

                def decided(_id: int, seen: float, _stored: float) -> None:
                    visible.append(seen)
                    cpu.append((cpu_seconds(server.server.pid), cpu_seconds(worker.pid)))

                replay(server.url, server.token, run["id"], on_decided=decided)
                # Proposal k visible -> its decision stored -> proposal k+1 visible.
                round_trips = list(np.diff(visible) * 1000.0)
                trivial = []
                for _ in range(args.trivial):
                    started = time.perf_counter()
                    http.get("/healthz").raise_for_status()
                    trivial.append((time.perf_counter() - started) * 1000.0)
        finally:
            server.stop()
    print(
        json.dumps(
            {
                "decision_round_trip": percentiles(round_trips, TARGET_P99_MS),
                "trivial_get_healthz": percentiles(trivial, TARGET_P99_MS),
                # Between the first decision and the last: what one decision costs each process.
                "cpu_ms_per_decision": {
                    name: round((cpu[-1][i] - cpu[0][i]) * 1000 / (len(cpu) - 1), 2)
                    for i, name in enumerate(("server", "worker"))
                },
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
