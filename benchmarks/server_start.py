"""What a web process costs to start: seconds from spawn to the first `/healthz` 200, and its
resident memory then and after a few requests.

Starts `overseer`'s uvicorn server (as `overseer serve` and the tests do) `--starts` times on a
new SQLite file, each on its own port, one at a time; `--checkout DIR` runs the server from
another checkout of the repository (for example a `git worktree` of an earlier commit) with this
checkout's virtualenv, so two commits can be compared in one run (`--checkout` repeated: they are
interleaved). Medians.

    PYTHONPATH=. .venv/bin/python benchmarks/server_start.py [--starts 5] [--checkout DIR ...]
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

# The app's migrations are imported from the checkout, not an installed package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.core.db import upgrade_database  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TOKEN = "benchmark-token-0123456789abcdef"
PAGES = ("/api/runs", "/openapi.json", "/signin")


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for {pid}")


def one_start(checkout: Path, tmp: Path) -> tuple[float, float, float]:
    """(seconds to the first /healthz 200, MiB resident then, MiB after `PAGES`)."""
    port = free_port()
    database = tmp / f"start-{port}.sqlite"
    env = {
        **os.environ, "PYTHONPATH": str(checkout), "OVERSEER_TOKEN": TOKEN,
        "OVERSEER_DATABASE_URL": f"sqlite:///{database}",
    }  # fmt: skip
    upgrade_database(env["OVERSEER_DATABASE_URL"])  # this checkout's migrations, for both
    start = time.perf_counter()
    server = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "app.main:create_app", "--factory", "--host",
         "127.0.0.1", "--port", str(port), "--log-level", "warning"],
        env=env, cwd=checkout, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        url = f"http://127.0.0.1:{port}"
        while True:
            if server.poll() is not None:
                raise RuntimeError(f"the server at {checkout} exited ({server.returncode})")
            try:
                if httpx.get(f"{url}/healthz", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                time.sleep(0.02)
        seconds = time.perf_counter() - start
        at_start = rss_mib(server.pid)
        with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {TOKEN}"}) as client:
            for page in PAGES:
                client.get(page).raise_for_status()
        return seconds, at_start, rss_mib(server.pid)
    finally:
        server.terminate()
        server.wait(20)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=5)
    parser.add_argument("--checkout", action="append", type=Path, default=[])
    args = parser.parse_args()
    checkouts = [REPO, *args.checkout]
    found: dict[Path, list[tuple[float, float, float]]] = {c: [] for c in checkouts}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.starts):
            for checkout in checkouts:
                found[checkout].append(one_start(checkout, Path(tmp)))
    for checkout, rows in found.items():
        seconds, at_start, after = (statistics.median(column) for column in zip(*rows, strict=True))
        print(f"{checkout}: start {seconds:.2f} s, {at_start:.0f} MiB resident at start, "
              f"{after:.0f} MiB after {len(PAGES)} requests (medians of {len(rows)})")  # fmt: skip


if __name__ == "__main__":
    main()
