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
MEMORY_MB = 256


def address_space_limit(pid: int) -> int | None:
    """The process's soft RLIMIT_AS in bytes, None when unlimited."""
    for line in Path(f"/proc/{pid}/limits").read_text().splitlines():
        if line.startswith("Max address space"):
            soft = line.split()[3]
            return None if soft == "unlimited" else int(soft)
    raise AssertionError(f"no address-space line for {pid}")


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
        return b"".join(
            [piece async for piece in labels_csv_bytes(db_url, run_id, NAMES, MEMORY_MB)]
        )

    assert asyncio.run(whole()).decode() == "".join(decisions.labels_csv(db_url, run_id, NAMES))
    assert export_children() == []


def test_a_client_that_goes_away_ends_its_child(db_url: str) -> None:
    run_id = add_run(db_url)
    add_labels(db_url, run_id, 3 * decisions.CSV_BATCH)  # ~400 KB: more than a pipe holds

    async def first_piece_then_leave() -> tuple[bytes, list[int], list[int | None]]:
        export = labels_csv_bytes(db_url, run_id, NAMES, MEMORY_MB)
        piece = await anext(export)
        running = export_children()
        limits = [address_space_limit(pid) for pid in running]
        # A slow client: the child fills the pipe and the reader's buffer past its limit, so the
        # reader pauses (the full suite of stop 33 hung here for good: asyncio's wait() also
        # waits for the pipe's end, which a paused reader never reads).
        await asyncio.sleep(1.0)
        await asyncio.wait_for(export.aclose(), 30)  # what the server does when its client goes
        return piece, running, limits

    piece, running, limits = asyncio.run(first_piece_then_leave())
    assert piece.startswith(b"proposal,seq,episode,step,")
    assert len(running) == 1  # the child was there, blocked on its full pipe
    # It writes under a memory limit: what it had mapped once imported, plus MEMORY_MB.
    assert limits[0] is not None and limits[0] > MEMORY_MB * 2**20
    assert export_children() == []  # and is gone (killed and reaped)
