"""The client's side of the external-run API (`app.api.routes.external`), over HTTP.

Every call retries while the server is away (a restart, a lost network), saying so every few
seconds; nothing is assumed meanwhile, so no action runs without a decision. A retried write is
harmless: the server stores each proposal, decision and episode once.
"""

from __future__ import annotations

import logging
import queue
import socket
import threading
import time
from typing import Any

import httpx

from trainer.types import Decision, Proposal

log = logging.getLogger("overseer.client")

RETRY_S = 0.5
SAY_EVERY_S = 5.0
BODY_BYTES = 48_000
"""A report's decisions per request, in JSON bytes: under the server's 64 KiB body limit with
room for the episodes."""
ITEMS = 200
"""Decisions or episodes per request at most (the server takes 250)."""
PREFIXES = 16
"""Episodes' executed actions per request at most (the server takes 16)."""
DECISION_BYTES = 200
"""The most one decision takes in a report's JSON (its numbers at their longest)."""
WAIT_S = 5.0
"""The longest wait of one long poll for a person's decision."""


class ServerError(RuntimeError):
    """The server refused a call (the message is its answer)."""


def _situation(proposal: Proposal) -> dict[str, Any]:
    return {
        "seq": proposal.seq,
        "episode": proposal.episode,
        "step": proposal.step,
        "state": proposal.state,
        "action": proposal.action,
        "reset_seed": proposal.reset_seed,
        "executed": list(proposal.executed),
    }


class ServerClient:
    """One external run's calls to an Overseer server."""

    def __init__(self, url: str, token: str, timeout_s: float = 30.0) -> None:
        self.url = url.rstrip("/")
        transport = httpx.HTTPTransport(
            socket_options=[(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)]
        )
        self.http = httpx.Client(
            transport=transport,
            base_url=self.url,
            headers={"Authorization": f"Bearer {token}"},
            timeout=timeout_s,
        )
        self.run_id: int | None = None

    def close(self) -> None:
        self.http.close()

    def call(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        """The server's answer, retried until it has one; a refusal raises `ServerError`."""
        said = 0.0
        while True:
            try:
                response = self.http.request(method, path, **kwargs)
                if response.status_code not in (502, 503, 504):
                    break
                problem = f"it answered {response.status_code}"
            except httpx.TransportError as exc:
                problem = f"{type(exc).__name__}: {exc}"
            if time.monotonic() - said >= SAY_EVERY_S:
                said = time.monotonic()
                log.warning(
                    "Overseer server %s unreachable (%s); retrying. The env waits: no action "
                    "runs without a decision.",
                    self.url,
                    problem,
                )
            time.sleep(RETRY_S)
        if response.status_code >= 400:
            try:
                detail = response.json().get("detail", response.text)
            except ValueError:
                detail = response.text
            raise ServerError(f"{method} {path}: {response.status_code} {detail}")
        return response

    # ---- the run ----

    def create_run(self, body: dict[str, Any]) -> dict[str, Any]:
        run = self.call("POST", "/api/external/runs", json=body).json()
        self.run_id = run["id"]
        return run

    def finish(self) -> None:
        self.call("POST", f"/api/external/runs/{self.run_id}/finish")

    def report(
        self,
        decisions: list[dict[str, Any]],
        executed: dict[int, list[int]],
        episodes: list[dict[str, Any]],
    ) -> None:
        """Sends a batch of decisions (each episode's executed actions once: a decision at step
        k was made after the first k) in bodies under the server's limit, episodes with the last."""
        path = f"/api/external/runs/{self.run_id}/report"
        chunk: list[dict[str, Any]] = []
        prefixes: dict[int, list[int]] = {}
        size = 0
        for item in decisions:
            grows = DECISION_BYTES
            if item["episode"] not in prefixes:
                grows += 12 * len(executed[item["episode"]]) + 40
            full = len(chunk) == ITEMS or (
                item["episode"] not in prefixes and len(prefixes) == PREFIXES
            )
            if chunk and (size + grows > BODY_BYTES or full):
                self._post_report(path, chunk, prefixes, [])
                chunk, prefixes, size = [], {}, 0
                grows = DECISION_BYTES + 12 * len(executed[item["episode"]]) + 40
            chunk.append(item)
            prefixes[item["episode"]] = executed[item["episode"]]
            size += grows
        parts = [episodes[i : i + ITEMS] for i in range(0, len(episodes), ITEMS)] or [[]]
        for part in parts[:-1]:
            self._post_report(path, [], {}, part)
        self._post_report(path, chunk, prefixes, parts[-1])

    def _post_report(
        self,
        path: str,
        decisions: list[dict[str, Any]],
        executed: dict[int, list[int]],
        episodes: list[dict[str, Any]],
    ) -> None:
        prefixes = [{"episode": e, "executed": actions} for e, actions in executed.items()]
        body = {"decisions": decisions, "executed": prefixes, "episodes": episodes}
        self.call("POST", path, json=body)

    # ---- the person ----

    def ask(self, proposal: Proposal) -> Decision:
        """Stores the proposal for a person and waits (without end) for their decision: each
        POST waits up to `WAIT_S` for it, and the next posts the same proposal again (stored
        once) and waits on."""
        path = f"/api/external/runs/{self.run_id}/proposals"
        body, params = _situation(proposal), {"wait_s": WAIT_S}
        start = time.monotonic()
        answer = self.call("POST", path, json=body, params=params).json()
        while answer["decision"] is None:
            answer = self.call("POST", path, json=body, params=params).json()
        return Decision(
            block=answer["decision"] == "block",
            decided_by="human",
            seconds=time.monotonic() - start,
        )

    # ---- the blocker ----

    def fitted_blocker(self, labels: int) -> bytes:
        """Asks a worker to fit the blocker on the first `labels` labels and waits for it."""
        self.call("POST", f"/api/external/runs/{self.run_id}/fit", json={"labels": labels})
        said = time.monotonic()
        while True:
            response = self.call(
                "GET", f"/api/external/runs/{self.run_id}/blocker", params={"labels": labels}
            )
            if response.status_code == 200:
                return response.content
            if time.monotonic() - said >= SAY_EVERY_S * 6:
                said = time.monotonic()
                log.warning("waiting for a worker to fit the blocker on %d labels", labels)
            time.sleep(0.05)


class Reporter(threading.Thread):
    """Sends the reports from a thread of its own, so a step never waits on the network (a
    report of a few hundred decisions takes the server a tenth of a second or more)."""

    def __init__(self, url: str, token: str, run_id: int) -> None:
        super().__init__(daemon=True, name="overseer-reporter")
        self.server = ServerClient(url, token)
        self.server.run_id = run_id
        self.batches: queue.Queue[tuple | None] = queue.Queue()
        self.error: BaseException | None = None

    def run(self) -> None:
        while (batch := self.batches.get()) is not None:
            try:
                if self.error is None:
                    self.server.report(*batch)
            except BaseException as exc:  # raised again in the stepping thread
                self.error = exc
            finally:
                self.batches.task_done()
        self.batches.task_done()

    def send(self, *batch: Any) -> None:
        self.check()
        self.batches.put(batch)

    def drain(self) -> None:
        """Returns once every batch sent is stored."""
        self.batches.join()
        self.check()

    def check(self) -> None:
        if self.error is not None:
            raise ServerError(f"a report failed: {self.error}") from self.error

    def stop(self) -> None:
        self.batches.put(None)
        self.join()
        self.server.close()
