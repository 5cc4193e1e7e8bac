"""What a web process costs to start: seconds from spawn to the first `/healthz` 200, and its
resident memory then and after a few requests.

Starts the server as the tests do (`tests.support.servers.LiveServer`: uvicorn, a new SQLite
file, its own port) `--starts` times, one at a time; `--checkout DIR` runs it from another
checkout of the repository as well (for example a `git worktree` of an earlier commit, with this
checkout's virtualenv), interleaved, so two commits are compared in one run. The start is timed to
`LiveServer.start_server`'s return, which looks for `/healthz` every 0.1 s. Medians.

    PYTHONPATH=. .venv/bin/python benchmarks/server_start.py [--starts 5] [--checkout DIR ...]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

# The test tooling (`tests.support`) is imported from the checkout, not an installed package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.core.db import upgrade_database  # noqa: E402
from tests.support.measure import rss_mb  # noqa: E402
from tests.support.servers import REPO, LiveServer  # noqa: E402

REQUESTS = ("/api/runs", "/openapi.json", "/signin")


def one_start(checkout: Path, tmp: Path) -> tuple[float, float, float]:
    """(seconds to the first /healthz 200, MiB resident then, MiB after `REQUESTS`)."""
    server = LiveServer(tmp, repo=checkout)
    upgrade_database(server.db_url)  # this checkout's migrations, for both
    start = time.perf_counter()
    server.start_server()
    try:
        seconds = time.perf_counter() - start
        assert server.server is not None
        at_start = rss_mb(server.server.pid)
        with server.client() as client:
            for path in REQUESTS:
                client.get(path).raise_for_status()
        return seconds, at_start, rss_mb(server.server.pid)
    finally:
        server.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=5)
    parser.add_argument("--checkout", action="append", type=Path, default=[])
    args = parser.parse_args()
    checkouts = [REPO, *args.checkout]
    found: dict[Path, list[tuple[float, float, float]]] = {c: [] for c in checkouts}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.starts):
            for j, checkout in enumerate(checkouts):
                folder = Path(tmp) / f"{i}-{j}"
                folder.mkdir()
                found[checkout].append(one_start(checkout, folder))
    for checkout, rows in found.items():
        seconds, at_start, after = (statistics.median(column) for column in zip(*rows, strict=True))
        print(f"{checkout}: start {seconds:.2f} s, {at_start:.0f} MiB resident at start, "
              f"{after:.0f} MiB after {len(REQUESTS)} requests "
              f"(medians of {len(rows)})")  # fmt: skip


if __name__ == "__main__":
    main()
