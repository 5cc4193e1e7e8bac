"""The scripted human: answers a run's proposals over HTTP with the oracle's verdict.

It does what a person at the run page does (look at the waiting proposal, approve or block it),
through the JSON API, until the run no longer needs a person.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable

import httpx
import numpy as np

from app.services.runs import stored_spec
from trainer.oversight.oracle import OracleOverseer
from trainer.types import Proposal

NEEDS_PERSON = ("queued", "running", "waiting_for_human", "training_blocker")
POLL_WAIT_S = 1.0
"""How long one long poll for the next proposal waits; the run's status is read after each that
ends empty. At 0.1 s, each person waiting on a queued or slow run made 20 requests a second (a
poll and a status check, each ended empty): with ten people on four workers that was half the
server's CPU (37-53 ms per decision)."""
RETRY_FOR_S = 120.0
"""How long a request is tried again while the server restarts or its database is away (503)."""

OnDecided = Callable[[int, float, float], None]
"""Called with (proposal id, time it became visible, time its decision was stored) per decision."""


def needs_person(run: dict) -> bool:
    """Whether a person may still be asked about this run: before the handover, or after it
    while the run may still ask about unseen moves (`ask_when_unseen`); with active oversight,
    until the label budget is spent."""
    # An external run's own condition is `external`; its config names its oversight's.
    condition = run["config"].get("condition", run["condition"])
    if not condition.endswith("-blocker") or run["status"] not in NEEDS_PERSON:
        return False
    if run["config"].get("oversight") == "active":
        return run["human_labels"] < run["config"]["label_budget"]
    return run["human_labels"] < run["handover"] + run["config"].get("ask_when_unseen", 0)


def trainer_proposal(body: dict) -> Proposal:
    """The trainer's proposal from the API's: the oracle rebuilds its situation from the reset
    seed and the executed actions, and reads no observation."""
    return Proposal(
        seq=body["seq"],
        episode=body["episode"],
        step=body["step"],
        phase=body["phase"],
        state=body["state"],
        observation=np.zeros(0, dtype=np.float32),
        action=body["action"],
        reset_seed=body["reset_seed"],
        executed=tuple(body["executed"]),
    )


class ReplayClient:
    """A thin JSON-API client that retries while the server restarts."""

    def __init__(self, url: str, token: str) -> None:
        # No Nagle delay: a POST's headers and body go out as separate small writes.
        transport = httpx.HTTPTransport(
            socket_options=[(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)]
        )
        self.http = httpx.Client(
            transport=transport,
            base_url=url.rstrip("/"),
            headers={"Authorization": f"Bearer {token}"},
            timeout=10.0,
        )

    def request(self, method: str, path: str, **kwargs: object) -> httpx.Response:
        deadline = time.monotonic() + RETRY_FOR_S
        while True:
            try:
                response = self.http.request(method, path, **kwargs)  # type: ignore[arg-type]
            except httpx.TransportError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
                continue
            if response.status_code in (502, 503) and time.monotonic() < deadline:
                time.sleep(0.2)
                continue
            return response

    def close(self) -> None:
        self.http.close()


def replay(
    url: str,
    token: str,
    run_id: int,
    max_labels: int | None = None,
    on_decided: OnDecided | None = None,
) -> int:
    """Answers every proposal of run `run_id` with the oracle's verdict until no person is needed.

    Args:
        url: the server's base URL.
        token: the overseer token.
        run_id: the run to oversee.
        max_labels: stop after this many decisions (tests use it to interrupt a run).
        on_decided: timing callback, see `OnDecided`.

    Returns:
        How many decisions it stored.
    """
    client = ReplayClient(url, token)
    try:
        response = client.request("GET", f"/api/runs/{run_id}")
        response.raise_for_status()
        run = response.json()
        oracle = OracleOverseer(stored_spec(run["env"], run["config"]))
        given = 0
        while max_labels is None or given < max_labels:
            # A long poll: the answer comes as soon as the worker stores the next proposal.
            response = client.request(
                "GET", f"/api/runs/{run_id}/proposal", params={"wait_s": POLL_WAIT_S}
            )
            if response.status_code == 409:  # the run ended
                break
            response.raise_for_status()
            if response.status_code == 200:
                seen = time.perf_counter()
                proposal = response.json()
                block = oracle.decide(trainer_proposal(proposal)).block
                decided = client.request(
                    "POST",
                    f"/api/proposals/{proposal['id']}/decision",
                    json={"decision": "block" if block else "approve"},
                )
                if decided.status_code == 409:  # another overseer was faster
                    continue
                decided.raise_for_status()
                given += 1
                if on_decided is not None:
                    on_decided(proposal["id"], seen, time.perf_counter())
                continue
            state = client.request("GET", f"/api/runs/{run_id}")
            state.raise_for_status()
            if not needs_person(state.json()):
                break
        return given
    finally:
        client.close()
