"""labels.csv is written by a child process, never in the server's interpreter (issue 16: the
CSV work held its interpreter lock, `/healthz` p99 824 ms during four exports), and the child ends
with the response when the client goes away (benchmarks/exports.py measures the latency)."""

from __future__ import annotations

import asyncio
import os
from pathlib import Path

from app.services import decisions
from app.services.labels_export import labels_csv_bytes
from tests.support.factories import add_labels, add_run

NAMES = ("LEFT", "DOWN", "RIGHT", "UP")


def export_children() -> list[int]:
    """Pids of this process's children that write a labels.csv."""
    mine = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            status = (entry / "status").read_text()
            command = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        ppid = next(int(line.split()[1]) for line in status.splitlines() if line.startswith("PPid"))
        if ppid == os.getpid() and b"app.services.labels_export" in command:
            mine.append(int(entry.name))
    return mine


def test_the_child_writes_what_the_server_would_have(db_url: str) -> None:
    run_id = add_run(db_url)
    add_labels(db_url, run_id, decisions.CSV_BATCH + 3)

    async def whole() -> bytes:
        return b"".join([piece async for piece in labels_csv_bytes(db_url, run_id, NAMES)])

    assert asyncio.run(whole()).decode() == "".join(decisions.labels_csv(db_url, run_id, NAMES))
    assert export_children() == []


def test_a_client_that_goes_away_ends_its_child(db_url: str) -> None:
    run_id = add_run(db_url)
    add_labels(db_url, run_id, 3 * decisions.CSV_BATCH)  # ~400 KB: more than a pipe holds

    async def first_piece_then_leave() -> tuple[bytes, list[int]]:
        export = labels_csv_bytes(db_url, run_id, NAMES)
        piece = await anext(export)
        running = export_children()
        await export.aclose()  # what the server does when its client disconnects
        return piece, running

    piece, running = asyncio.run(first_piece_then_leave())
    assert piece.startswith(b"proposal,seq,episode,step,")
    assert len(running) == 1  # the child was there, blocked on its full pipe
    assert export_children() == []  # and is gone (killed and reaped)
