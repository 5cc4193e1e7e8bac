"""Exports in constant memory: 4 concurrent `labels.csv` of 1 000 000 labels each.

The labels are bulk-inserted (`tests.support.factories.add_labels`), a real server (no worker)
serves them, four clients download the CSV at once (reading as it streams), and meanwhile a probe
asks `/healthz` every 50 ms and the server's RSS (and its children's, which write the CSV) is
sampled every 0.2 s. Targets (issue 16): web RSS growth <= 100 MB, `/healthz` p99 <= 100 ms
(before: 389 -> 3 350 MB for one, 12 440 MB peak and `/healthz` up to 26.6 s for four).

    PYTHONPATH=. .venv/bin/python benchmarks/exports.py [--labels 1000000] [--clients 4]
        [--engine sqlite|postgresql] [--keep DIR]

`--keep DIR` keeps the SQLite database there, and a later run with it skips the insert (a loaded
2-core machine took about 20 minutes to insert a million labels).
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# The test tooling (`tests.support`) is imported from the checkout, not an installed package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import httpx  # noqa: E402

from app.core.db import upgrade_database  # noqa: E402
from tests.support.factories import TOKEN, add_labels, add_run  # noqa: E402
from tests.support.measure import percentiles, rss_mb  # noqa: E402
from tests.support.postgres import PostgresServer  # noqa: E402
from tests.support.servers import LiveServer  # noqa: E402


def children_rss_mb(pid: int) -> float:
    """The RSS of the server's child processes together (its export children write the CSV)."""
    total = 0.0
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            status = (entry / "status").read_text()
        except OSError:
            continue  # it ended meanwhile
        fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
        if int(fields["PPid"]) == pid and "VmRSS" in fields:
            total += int(fields["VmRSS"].split()[0]) / 1024.0
    return total


def download(server: LiveServer, run_id: int) -> subprocess.Popen:
    """One client downloading the CSV: curl, in a process of its own, so the clients share no
    interpreter lock with the probe of `/healthz`."""
    return subprocess.Popen(
        ["curl", "-sS", "-o", "/dev/null", "-w", "%{time_total} %{size_download}",
         "-H", f"Authorization: Bearer {TOKEN}", f"{server.url}/api/runs/{run_id}/labels.csv"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip


def measure(tmp: Path, url: str | None, labels: int, clients: int) -> dict:
    server = LiveServer(tmp, token=TOKEN, database_url=url)
    reused = url is None and (tmp / "overseer.sqlite").exists()
    upgrade_database(server.db_url)
    started = time.perf_counter()
    if reused:
        run_id = 1
    else:
        run_id = add_run(server.db_url, status="finished")
        add_labels(server.db_url, run_id, labels)
    insert_s = time.perf_counter() - started
    server.start_server()
    try:
        assert server.server is not None
        pid = server.server.pid
        httpx.get(f"{server.url}/healthz")
        before = rss_mb(pid)
        downloads = [download(server, run_id) for _ in range(clients)]
        health_ms, peak, children_peak = [], before, 0.0
        probe = httpx.Client(base_url=server.url, timeout=60)
        next_rss = 0.0
        while any(process.poll() is None for process in downloads):
            asked = time.perf_counter()
            assert probe.get("/healthz").status_code == 200
            health_ms.append((time.perf_counter() - asked) * 1000.0)
            if asked >= next_rss:
                peak, next_rss = max(peak, rss_mb(pid)), asked + 0.2
                children_peak = max(children_peak, children_rss_mb(pid))
            time.sleep(0.05)
        probe.close()
        done = []
        for process in downloads:
            seconds, size = process.communicate()[0].split()
            done.append({"seconds": round(float(seconds), 1), "mb": round(int(size) / 2**20, 1)})
        return {
            "labels": labels, "clients": clients, "insert_s": round(insert_s, 1),
            "downloads": done, "rss_before_mb": round(before, 1), "rss_peak_mb": round(peak, 1),
            "rss_growth_mb": round(peak - before, 1),
            "children_rss_peak_mb": round(children_peak, 1),
            "healthz": percentiles(health_ms, 100.0),
            "healthz_max_ms": round(max(health_ms), 1),
        }  # fmt: skip
    finally:
        server.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--labels", type=int, default=1_000_000)
    parser.add_argument("--clients", type=int, default=4)
    parser.add_argument("--engine", choices=["sqlite", "postgresql"], default="sqlite")
    parser.add_argument("--keep", type=Path, help="a folder for the SQLite database, kept")
    args = parser.parse_args()
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # a timeout still stops the server
    with tempfile.TemporaryDirectory(prefix="overseer-exports-") as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        postgres = PostgresServer().start() if args.engine == "postgresql" else None
        try:
            url = postgres.new_database() if postgres else None
            result = measure(folder, url, args.labels, args.clients)
        finally:
            if postgres:
                postgres.stop()
    print(json.dumps({"engine": args.engine, **result}, indent=2))


if __name__ == "__main__":
    main()
