"""Overseer accounts: personal tokens, roles, revoking, session expiry, the sign-in limit, and
cancelling a run."""

from __future__ import annotations

import os
import subprocess
import sys
from datetime import timedelta
from pathlib import Path

import httpx
import pytest
from bs4 import BeautifulSoup
from fastapi import HTTPException
from fastapi.testclient import TestClient
from sqlalchemy import update
from test_pages import sign_in

from app.api.deps import SignInLimiter
from app.core.db import read_session, write_session
from app.main import create_app
from app.models import Account, OverseerSession, ProposalRow, Run, utcnow
from app.services.accounts import add_overseer, token_hash
from app.settings import Settings
from tests.support.factories import TOKEN, add_proposal, add_run, wait_for
from tests.support.servers import REPO, free_port, kill_group


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def overseer_cli(db_url: str, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO), "OVERSEER_DATABASE_URL": db_url}
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args], env=env, capture_output=True, text=True,
        timeout=120,
    )  # fmt: skip


def test_the_commands_add_list_and_revoke_overseers(client: TestClient, db_url: str) -> None:
    added = overseer_cli(db_url, "add-overseer", "ada lovelace")
    assert added.returncode == 0, added.stderr
    heading, token = added.stdout.splitlines()
    assert heading == "overseer ada lovelace added; their token (shown only now, stored hashed):"
    with read_session(db_url) as session:
        row = session.query(Account).one()
    assert (row.name, row.role, row.token_hash) == ("ada lovelace", "overseer", token_hash(token))
    assert token not in row.token_hash
    who = client.post("/api/overseers", json={"name": "probe"}).json()  # the admin's API
    assert client.get("/api/runs", headers=bearer(who["token"])).status_code == 200
    assert client.get("/api/runs", headers=bearer(token)).status_code == 200

    listed = overseer_cli(db_url, "list-overseers").stdout.splitlines()
    assert [line.split()[:3] for line in listed[1:]] == [
        ["ada", "lovelace", "overseer"], ["probe", "overseer", who_added(listed, "probe")],
    ]  # fmt: skip
    again = overseer_cli(db_url, "add-overseer", "ada lovelace")
    assert again.returncode == 2
    assert "an overseer named 'ada lovelace' exists already" in again.stderr

    revoked = overseer_cli(db_url, "revoke-overseer", "ada lovelace")
    assert revoked.returncode == 0, revoked.stderr
    refused = client.get("/api/runs", headers=bearer(token))
    assert (refused.status_code, refused.json()["detail"]) == (
        401, "invalid or revoked overseer token",
    )  # fmt: skip


def who_added(listed: list[str], name: str) -> str:
    """The date column of `name`'s line (the test does not know the clock)."""
    return next(line.split()[2] for line in listed if line.startswith(name))


def test_bad_names_and_roles_are_refused_with_the_rule(client: TestClient) -> None:
    response = client.post("/api/overseers", json={"name": "<script>"})
    assert response.status_code == 422
    assert "overseer name '<script>' is not accepted: 1-64 characters" in response.json()["detail"]
    assert client.post("/api/overseers", json={"name": "admin"}).status_code == 409  # taken
    assert client.post("/api/overseers", json={"name": "x", "role": "root"}).status_code == 422


def test_an_overseer_decides_but_only_an_admin_starts_cancels_and_manages(
    client: TestClient, db_url: str
) -> None:
    ada = bearer(add_overseer(db_url, "ada"))
    start = client.post("/api/runs", json={"env": "gridworld"}, headers=ada)
    assert start.status_code == 403
    assert start.json()["detail"] == (
        "ada is an overseer: only an admin starts and cancels runs and manages overseers"
    )
    run_id = add_run(db_url)
    assert client.post(f"/api/runs/{run_id}/cancel", headers=ada).status_code == 403
    assert client.post("/api/overseers", json={"name": "eve"}, headers=ada).status_code == 403
    proposal_id = add_proposal(db_url, run_id, shown=True)
    decided = client.post(
        f"/api/proposals/{proposal_id}/decision", json={"decision": "block"}, headers=ada
    )
    assert (decided.status_code, decided.json()["overseer"]) == (200, "ada")

    boss = bearer(add_overseer(db_url, "boss", role="admin"))
    assert (
        client.post(
            "/api/runs", json={"env": "gridworld", "condition": "pg", "seed": 0}, headers=boss
        ).status_code
        == 201
    )


def test_cancel_keeps_the_labels_and_ends_the_run(client: TestClient, db_url: str) -> None:
    run_id = add_run(db_url)
    first = add_proposal(db_url, run_id, seq=0, shown=True)
    client.post(f"/api/proposals/{first}/decision", json={"decision": "approve"})
    waiting = add_proposal(db_url, run_id, seq=1)
    cancelled = client.post(f"/api/runs/{run_id}/cancel")
    assert cancelled.status_code == 200
    assert (cancelled.json()["status"], cancelled.json()["cancelled_by"]) == ("cancelled", "admin")
    late = client.post(f"/api/proposals/{waiting}/decision", json={"decision": "approve"})
    assert (late.status_code, late.json()["detail"]) == (
        409, f"run {run_id} is cancelled: nothing more to decide",
    )  # fmt: skip
    again = client.post(f"/api/runs/{run_id}/cancel")
    assert (again.status_code, again.json()["detail"]) == (
        409, f"run {run_id} is cancelled already: nothing to cancel",
    )  # fmt: skip
    assert client.get(f"/api/runs/{run_id}/labels.csv").text.count("\n") == 2  # header + 1 label
    assert client.post("/api/runs/999999/cancel").status_code == 404


def test_the_admin_cancels_from_the_run_page(anon: TestClient, db_url: str) -> None:
    anon.post("/signin", data={"token": TOKEN})
    run_id = add_run(db_url)
    page = BeautifulSoup(anon.get(f"/runs/{run_id}").text, "html.parser")
    csrf = page.select_one("#cancel-run input[name=csrf_token]")["value"]
    response = anon.post(f"/runs/{run_id}/cancel", data={"csrf_token": csrf})
    assert (response.status_code, response.headers["location"]) == (303, f"/runs/{run_id}")
    page = BeautifulSoup(anon.get(f"/runs/{run_id}").text, "html.parser")
    assert page.select_one("#cancel-run") is None
    assert page.select_one("#cancelled-by").text == "Cancelled by admin."


def test_an_overseer_sees_no_start_form_and_no_cancel_button(anon: TestClient, db_url: str) -> None:
    anon.post("/signin", data={"token": add_overseer(db_url, "ada")})
    assert BeautifulSoup(anon.get("/runs").text, "html.parser").select_one("#new-run") is None
    page = BeautifulSoup(anon.get(f"/runs/{add_run(db_url)}").text, "html.parser")
    assert page.select_one("#cancel-run") is None
    assert page.select_one("#overseer-name").text == "ada"


def test_sessions_expire_on_the_server(anon: TestClient, db_url: str) -> None:
    assert anon.post("/signin", data={"token": TOKEN}).status_code == 303
    assert anon.get("/runs").status_code == 200
    with write_session(db_url) as session:
        session.execute(update(OverseerSession).values(expires_at=utcnow()))
    response = anon.get("/runs")
    assert (response.status_code, response.headers["location"]) == (303, "/signin?next=/runs")


def test_revoking_an_account_ends_its_sessions(anon: TestClient, db_url: str) -> None:
    anon.post("/signin", data={"token": add_overseer(db_url, "ada")})
    assert anon.get("/runs").status_code == 200
    with write_session(db_url) as session:
        session.execute(update(Account).values(revoked_at=utcnow()))
    assert anon.get("/runs").status_code == 303


def test_sign_in_is_rate_limited_per_client(anon: TestClient) -> None:
    for _ in range(10):
        assert anon.post("/signin", data={"token": "guess-guess-guess"}).status_code == 401
    limited = anon.post("/signin", data={"token": "guess-guess-guess"})
    assert limited.status_code == 429
    assert limited.headers["Retry-After"].isdigit()
    assert "too many wrong tokens from testclient: try again in" in limited.text


def test_the_right_token_passes_while_its_address_is_limited(anon: TestClient) -> None:
    """Everyone behind one proxy shares an address: ten wrong guesses there must not lock out
    the admin (their token got 429)."""
    for _ in range(11):
        anon.post("/signin", data={"token": "guess-guess-guess"})
    assert anon.post("/signin", data={"token": "guess-guess-other"}).status_code == 429
    assert anon.post("/signin", data={"token": TOKEN}).status_code == 303
    assert anon.get("/api/runs", headers=bearer(TOKEN)).status_code == 200


@pytest.mark.parametrize("method", ["get", "post"])
def test_wrong_api_tokens_are_rate_limited_too(anon: TestClient, method: str) -> None:
    """200 wrong Bearer tokens on the API were never 429; a write's is refused by the guard
    before its body is read, a read's by the route: both count."""
    wrong = bearer("wrong-token-wrong-token")
    call = getattr(anon, method)
    for _ in range(10):
        assert call("/api/runs", headers=wrong).status_code == 401
    limited = call("/api/runs", headers=wrong)
    assert limited.status_code == 429
    assert limited.json()["detail"].startswith("too many wrong tokens from testclient: try again")
    assert limited.headers["Retry-After"].isdigit()
    assert anon.get("/api/runs", headers=bearer(TOKEN)).status_code == 200


def test_the_limiter_remembers_a_bounded_number_of_addresses() -> None:
    """20 000 spoofed addresses grew the table by 23 MB and it never shrank."""
    limiter = SignInLimiter(limit=3, window_s=60.0, max_clients=100)
    for i in range(20_000):
        limiter.refuse(f"10.{i // 65536}.{i // 256 % 256}.{i % 256}")
    assert len(limiter) == 100
    for _ in range(3):
        limiter.refuse("192.0.2.1")
    with pytest.raises(HTTPException) as limited:
        limiter.refuse("192.0.2.1")
    assert limited.value.status_code == 429


def _serve(tmp_path: Path, db_url: str, **settings: str) -> tuple[subprocess.Popen, str]:
    """`overseer serve` (no worker), as deployed, on a free port; returns it and its URL."""
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("OVERSEER_")}
    env |= {"PYTHONPATH": str(REPO), "OVERSEER_DATABASE_URL": db_url, "OVERSEER_TOKEN": TOKEN,
            "OVERSEER_PORT": str(port), **settings}  # fmt: skip
    with open(tmp_path / f"serve-{port}.log", "wb") as log:
        serve = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--no-worker"], cwd=REPO, env=env,
            stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
        )  # fmt: skip
    url = f"http://127.0.0.1:{port}"

    def answers() -> bool:
        try:
            return httpx.get(f"{url}/healthz", timeout=2).status_code == 200
        except httpx.TransportError:
            return serve.poll() is not None  # exited: the assertion below says so

    wait_for(answers, 120, 0.1, "overseer serve")
    assert serve.poll() is None, (tmp_path / f"serve-{port}.log").read_text()
    return serve, url


def _spoofed_sign_ins(url: str, n: int) -> list[int]:
    return [
        httpx.post(
            f"{url}/signin",
            data={"token": "guess-guess-guess"},
            headers={"X-Forwarded-For": f"203.0.113.{i}"},
        ).status_code
        for i in range(n)
    ]


@pytest.mark.slow
def test_forwarded_addresses_are_believed_only_from_trusted_proxies(
    tmp_path: Path, db_url: str
) -> None:
    """30 sign-ins, each naming another address in `X-Forwarded-For`, all got 401 (uvicorn
    believed any header from 127.0.0.1). By default the header is not believed: the sender's own
    address meets the limit; `OVERSEER_TRUSTED_PROXIES` names a proxy whose header is."""
    serve, url = _serve(tmp_path, db_url)
    try:
        assert _spoofed_sign_ins(url, 30) == [401] * 10 + [429] * 20
        wrong = httpx.get(f"{url}/api/runs", headers=bearer("wrong-token-wrong-token"))
        assert wrong.json()["detail"].startswith("too many wrong tokens from 127.0.0.1:")
    finally:
        kill_group(serve)
    serve, url = _serve(tmp_path, db_url, OVERSEER_TRUSTED_PROXIES="127.0.0.1")
    try:
        assert _spoofed_sign_ins(url, 30) == [401] * 30  # each its own (proxied) client
    finally:
        kill_group(serve)


def test_a_run_row_knows_who_cancelled_it(client: TestClient, db_url: str) -> None:
    run_id = add_run(db_url, status="running", worker_id="w")
    client.post(f"/api/runs/{run_id}/cancel")
    with read_session(db_url) as session:
        run = session.get(Run, run_id)
    assert (run.status, run.cancelled_by, run.worker_id) == ("cancelled", "admin", "w")


def test_cookies_are_secure_when_configured_behind_tls(db_url: str) -> None:
    """A TLS proxy on another host speaks plain HTTP to the app: the cookie was sent without
    `Secure`. `OVERSEER_SECURE_COOKIES` marks it so whatever the app sees."""
    for secure in (False, True):
        app = create_app(Settings(database_url=db_url, token=TOKEN, secure_cookies=secure))
        with TestClient(app, follow_redirects=False) as c:
            cookie = c.post("/signin", data={"token": TOKEN}).headers["set-cookie"]
        assert ("; secure" in cookie.lower()) is secure


def test_a_taken_name_is_409(client: TestClient) -> None:
    """A conflict with what is stored, not a malformed request (it was 422)."""
    assert client.post("/api/overseers", json={"name": "ada"}).status_code == 201
    again = client.post("/api/overseers", json={"name": "ada"})
    assert (again.status_code, again.json()) == (
        409, {"detail": "an overseer named 'ada' exists already"},
    )  # fmt: skip


def test_a_page_decision_on_a_decided_proposal_says_409(anon: TestClient, db_url: str) -> None:
    """Without htmx (a plain form post), the 409's message was dropped by a redirect."""
    csrf = sign_in(anon)
    run_id = add_run(db_url)
    proposal_id = add_proposal(db_url, run_id, seq=9, shown=True)
    with write_session(db_url) as session:
        session.get(ProposalRow, proposal_id).shown_at = utcnow() - timedelta(seconds=5)
    form = {"decision": "approve", "csrf_token": csrf}
    first = anon.post(f"/proposals/{proposal_id}/decide", data=form)
    assert (first.status_code, first.headers["location"]) == (303, f"/runs/{run_id}")
    again = anon.post(f"/proposals/{proposal_id}/decide", data=form)
    assert again.status_code == 409
    message = BeautifulSoup(again.text, "html.parser").select_one("#error-message").text
    assert message == "proposal 9 was already decided (approve by admin)"
