"""Clients of a run page's live stream (`/runs/{id}/stream`), signed in as a browser would be."""

from __future__ import annotations

import html
import re
import threading
import time

import httpx

FRAME_SRC = re.compile(r'<img class="frame" id="frame" src="([^"]+)"')


def signed_in_client(url: str, token: str, name: str = "watcher") -> httpx.Client:
    client = httpx.Client(base_url=url, timeout=httpx.Timeout(30, read=None))
    response = client.post("/signin", data={"token": token, "name": name, "next": "/runs"})
    assert response.status_code == 303, response.text
    return client


class StreamReader(threading.Thread):
    """Reads `/runs/{id}/stream` into `events` ((event name, data) pairs) until closed; with
    `fetch_frames`, also gets each frame image a message shows, as a page does (`frames`: their
    statuses)."""

    def __init__(self, url: str, token: str, run_id: int, fetch_frames: bool = False) -> None:
        super().__init__(daemon=True)
        self.client = signed_in_client(url, token)
        self.run_id = run_id
        self.fetch_frames = fetch_frames
        self.frames: list[int] = []
        self.events: list[tuple[str, str]] = []
        self.status: int | None = None
        self.opened = threading.Event()
        self.error: BaseException | None = None
        self.bytes = 0

    def run(self) -> None:
        try:
            with self.client.stream("GET", f"/runs/{self.run_id}/stream") as response:
                self.status = response.status_code
                self.opened.set()
                name, data = "message", []
                for line in response.iter_lines():
                    self.bytes += len(line) + 1
                    if line == "":
                        if data:
                            self.events.append((name, "\n".join(data)))
                            self._fetch(self.events[-1][1])
                        name, data = "message", []
                    elif line.startswith("event:"):
                        name = line[6:].strip()
                    elif line.startswith("data:"):
                        data.append(line[5:].removeprefix(" "))
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc
            self.opened.set()

    def _fetch(self, data: str) -> None:
        found = FRAME_SRC.search(data) if self.fetch_frames else None
        if found:
            self.frames.append(self.client.get(html.unescape(found.group(1))).status_code)

    def close(self) -> None:
        self.client.close()

    def wait_for(self, predicate, timeout: float = 10.0) -> tuple[str, str]:  # noqa: ANN001
        """The first event since now... or before, matching `predicate`; fails after `timeout`."""
        deadline = time.monotonic() + timeout
        seen = 0
        while time.monotonic() < deadline:
            for event in self.events[seen:]:
                if predicate(event):
                    return event
            seen = len(self.events)
            time.sleep(0.02)
        raise AssertionError(f"no matching event in {timeout} s; got {self.events[-3:]}")
