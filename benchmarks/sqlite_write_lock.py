"""How late a waiting SQLite writer gets the write lock after its holder lets go.

One connection holds `BEGIN IMMEDIATE` for a while (50-500 ms, drawn); another asks for the lock
meanwhile, either through Overseer's `write_session` (which looks again every 0.5-2 ms) or through
a plain `sqlite3` connection with the same busy timeout (SQLite's own handler, which backs off to
100 ms between looks). Prints, for each, the p50 and p99 of (lock got - lock released).

    PYTHONPATH=. .venv/bin/python benchmarks/sqlite_write_lock.py [--tries 40]
"""

from __future__ import annotations

import argparse
import json
import random
import sqlite3
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

from sqlalchemy import text

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.core.db import BUSY_TIMEOUT_MS, upgrade_database, write_session  # noqa: E402
from tests.support.measure import percentiles  # noqa: E402


def _lateness_ms(path: Path, hold_s: float, take: Callable[[], None]) -> float:
    holder = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    holder.execute("BEGIN IMMEDIATE")
    released: list[float] = []

    def release() -> None:
        time.sleep(hold_s)
        holder.execute("COMMIT")
        released.append(time.perf_counter())

    thread = threading.Thread(target=release)
    thread.start()
    time.sleep(0.005)  # the waiter asks while the lock is held
    take()
    got = time.perf_counter()
    thread.join()
    holder.close()
    return (got - released[0]) * 1000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tries", type=int, default=40)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "lock.db"
        url = f"sqlite:///{path}"
        upgrade_database(url)
        plain = sqlite3.connect(
            path, isolation_level=None, check_same_thread=False, timeout=BUSY_TIMEOUT_MS / 1000
        )

        def take_plain() -> None:
            plain.execute("BEGIN IMMEDIATE")
            plain.execute("COMMIT")

        def take_overseer() -> None:
            with write_session(url) as session:
                session.execute(text("SELECT 1"))

        rng = random.Random(0)
        late: dict[str, list[float]] = {"sqlite busy handler": [], "overseer write_session": []}
        for _ in range(args.tries):  # interleaved, so both see the same machine
            hold = rng.uniform(0.05, 0.5)
            late["sqlite busy handler"].append(_lateness_ms(path, hold, take_plain))
            late["overseer write_session"].append(_lateness_ms(path, hold, take_overseer))
        plain.close()
    report = {name: percentiles(values) for name, values in late.items()}
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
