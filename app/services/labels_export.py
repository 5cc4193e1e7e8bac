"""`labels.csv` written by a child process; the web process only passes its bytes on.

Turning a million rows into CSV is Python work per row (the ORM's date parsing, the cells, the
writer): done in the server, even in a thread and in pieces, it held the interpreter lock so much
that `/healthz` took 824 ms (p99) while four exports ran. Here each export is
`python -m app.services.labels_export`, at a lower priority (`EXPORT_NICE`), reading the database
itself (`decisions.labels_csv`); the server reads the child's stdout on its event loop, a piece of
`PIECE_BYTES` at a time, and sends each on before it reads the next, so its memory stays the same
however long the export (the pipe's back-pressure holds the child while the client is slow).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import sys
from collections.abc import AsyncIterator, Sequence

log = logging.getLogger("overseer.export")

PIECE_BYTES = 1 << 16
"""Bytes read from the child, and sent to the client, at a time."""
EXPORT_NICE = 10
"""How much lower the child's priority is than the server's: an export is bulk work, and the
server's own answers (a person's next frame, `/healthz`) come first on a busy machine."""


async def labels_csv_bytes(
    url: str, run_id: int, names: Sequence[str], memory_mb: int
) -> AsyncIterator[bytes]:
    """The run's `labels.csv` (`decisions.labels_csv`), made by a child process, as it comes;
    the child may add `memory_mb` of address space past its imports.

    The child ends with the response: when the client goes away it is killed.
    """
    env = os.environ | {"PYTHONPATH": os.pathsep.join(os.path.abspath(p) for p in sys.path if p)}
    child = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "app.services.labels_export",
        stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE, env=env,
        start_new_session=True,
    )  # fmt: skip
    assert child.stdin is not None and child.stdout is not None
    try:
        child.stdin.write(
            json.dumps(
                {"url": url, "run_id": run_id, "names": list(names), "memory_mb": memory_mb}
            ).encode()
        )
        await child.stdin.drain()
        child.stdin.close()
        while piece := await child.stdout.read(PIECE_BYTES):
            yield piece
        if await child.wait() != 0:
            log.error("labels.csv of run %s ended early: exit status %s", run_id, child.returncode)
    finally:
        if child.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                child.kill()
        # What it wrote and nobody read is dropped to the pipe's end: asyncio's `wait()` also
        # waits for its pipes to close, and a reader paused by a slow client (its buffer past
        # the limit) never reads the end (the full suite hung there for good once).
        while await child.stdout.read(PIECE_BYTES):
            pass
        await child.wait()


def _write_labels() -> None:
    """The child: reads its request on stdin, writes the CSV on stdout."""
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # nothing printed by accident can end up in the CSV
    request = json.load(sys.stdin)
    os.nice(EXPORT_NICE)
    from app.services.decisions import labels_csv
    from trainer.envs.sandbox import limit_memory

    limit_memory(request["memory_mb"])

    with contextlib.suppress(BrokenPipeError):  # the client went away
        for piece in labels_csv(request["url"], request["run_id"], request["names"]):
            out.write(piece.encode())
        out.flush()


if __name__ == "__main__":
    _write_labels()
