"""What renewing a lease costs: the first statements of every write transaction a worker makes.

A real SQLite file (or `--database URL`), one queued run claimed; `Lease.renew()` (a write
transaction that only renews) timed in CPU milliseconds, interleaved with an empty write
transaction (what any write costs without the renewal) and with the ORM's bulk-update form of
the same two statements (what `Lease._renew` used before), `--rounds` rounds of `--renewals`
each; medians.

    PYTHONPATH=. .venv/bin/python benchmarks/lease_renewal.py [--renewals 300] [--rounds 8]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from sqlalchemy import update
from sqlalchemy.orm import Session

# The test tooling (`tests.support`) is imported from the checkout, not an installed package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.core import lease as leases  # noqa: E402
from app.core.db import db_time, upgrade_database  # noqa: E402
from app.models import ACTIVE_STATUSES, LeaseRow, Run  # noqa: E402
from tests.support.factories import add_run  # noqa: E402


def orm_renewal(lease: leases.Lease, session: Session) -> None:
    """The ORM's bulk-update form of the renewal's two statements."""
    held = session.execute(
        update(Run)
        .where(
            Run.id == lease.run_id,
            Run.worker_id == lease.worker_id,
            Run.status.in_(ACTIVE_STATUSES),
        )
        .values(lease_expires_at=db_time(lease.length_s), heartbeat_at=db_time())
    )
    assert held.rowcount == 1
    session.execute(
        update(LeaseRow)
        .where(LeaseRow.id == lease.lease_id)
        .values(expires_at=db_time(lease.length_s))
    )


def no_renewal(lease: leases.Lease, session: Session) -> None:
    session.connection()  # the transaction begins, and commits with nothing in it


def cpu_ms(lease: leases.Lease, renewal: Callable | None, count: int) -> float:
    """CPU milliseconds per `lease.renew()` with `renewal` in place of `Lease._renew`."""
    kept = leases.Lease._renew
    if renewal is not None:
        leases.Lease._renew = renewal  # type: ignore[method-assign]
    try:
        start = time.process_time()
        for _ in range(count):
            lease.renew()
        return (time.process_time() - start) / count * 1000.0
    finally:
        leases.Lease._renew = kept  # type: ignore[method-assign]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--renewals", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--database", default="", help="a database URL (default: a new SQLite)")
    args = parser.parse_args()
    url = args.database or f"sqlite:///{Path(tempfile.mkdtemp()) / 'lease.sqlite'}"
    upgrade_database(url)
    add_run(url)
    lease = leases.claim_run(url, "bench:1", 60.0)
    assert lease is not None
    forms = {"Lease._renew": None, "ORM bulk update": orm_renewal, "no renewal": no_renewal}
    timings: dict[str, list[float]] = {name: [] for name in forms}
    for _ in range(args.rounds):
        for name, renewal in forms.items():
            timings[name].append(cpu_ms(lease, renewal, args.renewals))
    for name, values in timings.items():
        print(f"{name:>16}: {statistics.median(values):.3f} ms CPU per write transaction (median)")


if __name__ == "__main__":
    main()
