"""Frames drawn in render processes of their own, never in the web server's request threads.

Drawing a frame runs the env's own code (`render()`): pygame is not safe to use from several
threads at once (FrozenLake failed with `pygame.surfarray has no attribute pixels3d` when six of
its frames were asked for together), and a large env can take seconds and gigabytes per frame (a
Minigrid of size 400: 22.7 s and +1.7 GB in the web process). So a server keeps a few render
processes (`python -m app.live.renderer`), each drawing one frame at a time under an address-space
limit (RLIMIT_AS) and a per-frame timeout; one that runs out of time or dies is replaced.

A request is one JSON line on the child's stdin, its answer one JSON line on a private copy of
its stdout (what the env's code prints goes to stderr). The child ends when its stdin closes, so
it never outlives the server, however the server ended. Its SDL and XDG settings let pygame draw
off-screen without a display (and without 549 lines of `XDG_RUNTIME_DIR is invalid` in the log).
"""

from __future__ import annotations

import base64
import contextlib
import json
import logging
import os
import queue
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from typing import IO, Any

log = logging.getLogger("overseer.render")

HEADLESS = {
    "SDL_VIDEODRIVER": "dummy",
    "SDL_AUDIODRIVER": "dummy",
    "PYGAME_HIDE_SUPPORT_PROMPT": "1",
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}
"""pygame off-screen, no audio device, no thread pools (each reserves address space)."""
STARTUP_LIMIT_S = 180.0
"""Seconds a child may take to import the drawing code (a loaded 2-core machine is slow); the
per-frame timeout counts only once it is ready."""
CACHE_FRAMES = 4096
"""PNGs kept in the server (a frame of a given situation and verdict never changes)."""


class RenderError(Exception):
    """A frame could not be drawn within the limits; the message says which and why."""


def headless_env() -> dict[str, str]:
    """The environment of a process that draws with pygame but has no display."""
    runtime = os.path.join(tempfile.gettempdir(), f"overseer-xdg-{os.getuid()}")
    os.makedirs(runtime, mode=0o700, exist_ok=True)
    return {**os.environ, **HEADLESS, "XDG_RUNTIME_DIR": runtime}


class _Child:
    """One render process and its pipes."""

    def __init__(self, memory_mb: int) -> None:
        env = headless_env()
        env["PYTHONPATH"] = os.pathsep.join(os.path.abspath(p) for p in sys.path if p)
        answer_read, answer_write = os.pipe()
        env["OVERSEER_RENDER_FD"] = str(answer_write)
        env["OVERSEER_RENDER_MEMORY_MB"] = str(memory_mb)
        self.process = subprocess.Popen(
            [sys.executable, "-m", "app.live.renderer"],
            stdin=subprocess.PIPE, env=env, pass_fds=(answer_write,), start_new_session=True,
        )  # fmt: skip
        os.close(answer_write)
        self.answers: IO[bytes] = os.fdopen(answer_read, "rb")
        self.ready = False

    def ask(self, request: dict[str, Any], timeout_s: float) -> dict[str, Any]:
        """Sends one request and reads its answer, or raises `RenderError` (the child is then
        unusable: the caller kills it)."""
        assert self.process.stdin is not None
        if not self.ready:
            # The child says "ready" once its imports are done: they do not count as the frame's.
            self._read(STARTUP_LIMIT_S, "start")
            self.ready = True
        try:
            self.process.stdin.write(json.dumps(request).encode() + b"\n")
            self.process.stdin.flush()
        except OSError:
            raise RenderError(self._ended()) from None
        return self._read(timeout_s, "frame")

    def _read(self, timeout_s: float, what: str) -> dict[str, Any]:
        ready, _, _ = select.select([self.answers], [], [], timeout_s)
        if not ready:
            raise RenderError(f"drawing took more than {timeout_s:g} s (the limit)")
        line = self.answers.readline()
        if not line:
            raise RenderError(self._ended())
        return json.loads(line)

    def _ended(self) -> str:
        code = self.process.wait()
        how = f"killed by {signal.Signals(-code).name}" if code < 0 else f"exit status {code}"
        return f"the render process ended ({how})"

    def kill(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.process.pid, signal.SIGKILL)
        self.process.wait()
        self.answers.close()
        if self.process.stdin is not None:
            with contextlib.suppress(OSError):
                self.process.stdin.close()


class Renderer:
    """Up to `processes` render processes, started when first needed, each drawing one frame at
    a time under `memory_mb` of address space and `timeout_s` per frame; finished PNGs are kept
    (`CACHE_FRAMES`)."""

    def __init__(self, processes: int, timeout_s: float, memory_mb: int) -> None:
        self.timeout_s, self.memory_mb = timeout_s, memory_mb
        self._idle: queue.Queue[_Child | None] = queue.Queue()
        for _ in range(processes):
            self._idle.put(None)  # a slot: its child starts on first use
        self._cache: OrderedDict[tuple, bytes] = OrderedDict()
        self._drawing: dict[tuple, Future[bytes]] = {}
        """Frames being drawn: a request for one waits for that drawing, not a second one."""
        self._fetched: OrderedDict[tuple, float] = OrderedDict()
        """When a request first got each frame (monotonic seconds), the newest `CACHE_FRAMES`."""
        self._lock = threading.Lock()
        self._closed = False
        self._ahead = ThreadPoolExecutor(processes, thread_name_prefix="render-ahead")

    def warm(self) -> None:
        """Starts every render process now, so no frame waits for a process's imports (a second
        process started on first use held a frame back for over 0.5 s)."""
        slots = [self._idle.get() for _ in range(self._idle.qsize())]
        for slot in slots:
            self._idle.put(slot or _Child(self.memory_mb))

    def frame(self, *args: Any, fetched: bool = True) -> bytes:
        """`app.live.frames.render_frame(*args)`, drawn in a render process; `fetched`: for a
        page's request (recorded, see `fetched_at`), not a drawing ahead of one.

        Raises:
            RenderError: it took longer than the timeout, needed more memory than the limit, or
                the env's drawing failed (the message says which).
        """
        key = _key(args)
        png = self._draw(key, args)
        if fetched:
            with self._lock:
                self._fetched.setdefault(key, time.monotonic())
                while len(self._fetched) > CACHE_FRAMES:
                    self._fetched.popitem(last=False)
        return png

    def fetched_at(self, *args: Any) -> float | None:
        """When a page's request first got this frame (monotonic), or None: not yet."""
        with self._lock:
            return self._fetched.get(_key(args))

    def _draw(self, key: tuple, args: tuple) -> bytes:
        with self._lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
            drawing = self._drawing.get(key)
            if drawing is None:
                drawing = self._drawing[key] = Future()
                mine = True
            else:
                mine = False
        if not mine:
            return drawing.result()
        try:
            png = base64.b64decode(self._call({"args": list(args)})["png"])
        except BaseException as exc:
            drawing.set_exception(exc)
            raise
        finally:
            with self._lock:
                self._drawing.pop(key, None)
        drawing.set_result(png)
        with self._lock:
            self._cache[key] = png
            while len(self._cache) > CACHE_FRAMES:
                self._cache.popitem(last=False)
        return png

    def draw_ahead(self, *args: Any) -> None:
        """Starts drawing a frame a page is about to ask for (the live stream is sending it), so
        its drawing overlaps the stream's message; returns at once (the page's request waits for
        this drawing, and reports any error)."""
        if self._closed:
            return
        future = self._ahead.submit(self.frame, *args, fetched=False)
        future.add_done_callback(lambda f: f.exception())

    def _call(self, request: dict[str, Any]) -> dict[str, Any]:
        if self._closed:
            raise RenderError("the server is shutting down")
        child = self._idle.get() or _Child(self.memory_mb)
        try:
            answer = child.ask(request, self.timeout_s)
        except BaseException:
            child.kill()  # mid-frame or dead: a fresh one takes its slot next time
            self._idle.put(None)
            raise
        self._idle.put(child)
        if "failed" in answer:
            raise RenderError(answer["failed"])
        return answer

    def close(self) -> None:
        """Ends the render processes (those busy end when their frame is done)."""
        self._closed = True
        self._ahead.shutdown(wait=False, cancel_futures=True)
        while True:
            try:
                child = self._idle.get_nowait()
            except queue.Empty:
                return
            if child is not None:
                child.kill()


def _key(args: tuple) -> tuple:
    return tuple(tuple(a) if isinstance(a, list) else a for a in args)


# ---- the child ------------------------------------------------------------------------------


def _draw(args: list[Any]) -> dict[str, Any]:
    from app.live.frames import render_frame

    spec_settings, reset_seed, executed, *rest = args
    png = render_frame(spec_settings, reset_seed, tuple(executed), *rest)
    return {"png": base64.b64encode(png).decode()}


def _serve_renders() -> None:
    answers = os.fdopen(int(os.environ.pop("OVERSEER_RENDER_FD")), "w")
    os.dup2(2, 1)  # what the env's code prints must not be taken for an answer
    import app.live.frames  # noqa: F401 - imported before the limit and the clock
    from trainer.envs.sandbox import limit_memory

    limit_memory(int(os.environ.pop("OVERSEER_RENDER_MEMORY_MB")))
    answers.write('{"ready": true}\n')
    answers.flush()
    for line in sys.stdin:
        started = time.perf_counter()
        try:
            reply = _draw(json.loads(line)["args"])
        except MemoryError:
            reply = {"failed": "drawing needed more memory than the render process's limit"}
        except Exception as exc:  # noqa: BLE001 - reported to the server, which answers 500
            reply = {"failed": f"drawing failed: {type(exc).__name__}: {exc}"}
        reply["seconds"] = time.perf_counter() - started
        answers.write(json.dumps(reply) + "\n")
        answers.flush()


if __name__ == "__main__":
    _serve_renders()
