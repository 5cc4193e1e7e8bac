"""The guard in front of every route: frame-blocking headers, a body limit enforced before the
body is read, authentication before any body is parsed, one answer for a stranger's stream."""

from __future__ import annotations

import socket
import time

import pytest
from bs4 import BeautifulSoup
from fastapi.testclient import TestClient
from test_pages import sign_in

from app.api.guard import CONTENT_SECURITY_POLICY, MAX_BODY_BYTES
from app.main import create_app
from app.settings import Settings
from tests.support.factories import TOKEN, add_run
from tests.support.servers import LiveServer


def raw_request(server: LiveServer, head: str, body: bytes = b"", wait_s: float = 10.0) -> bytes:
    """Sends `head` (and `body`) on a fresh socket; returns what the server answered in `wait_s`."""
    with socket.create_connection(("127.0.0.1", server.port), timeout=wait_s) as sock:
        sock.sendall(head.encode() + body)
        answer = b""
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and not _complete(answer):
            try:
                chunk = sock.recv(65536)
            except (TimeoutError, ConnectionResetError):
                break
            if not chunk:
                break
            answer += chunk
        return answer


def _complete(answer: bytes) -> bool:
    """Whether the head and as much body as its Content-Length says have arrived."""
    head, found, body = answer.partition(b"\r\n\r\n")
    if not found:
        return False
    for line in head.split(b"\r\n")[1:]:
        name, _, value = line.partition(b":")
        if name.strip().lower() == b"content-length":
            return len(body) >= int(value)
    return True


def test_declared_oversize_body_is_413_before_it_is_sent(server: LiveServer) -> None:
    # 200 MB announced, none sent: the answer comes at once, so the body was never waited for.
    head = (
        "POST /api/runs HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
        f"Authorization: Bearer {TOKEN}\r\nContent-Length: {200 * 2**20}\r\n\r\n"
    )
    answer = raw_request(server, head)
    assert answer.startswith(b"HTTP/1.1 413 ")
    body = answer.split(b"\r\n\r\n", 1)[1]
    assert body.startswith(b'{"detail": "request body too large: at most 65536 bytes')


def test_unauthenticated_post_is_401_before_its_body_is_sent(server: LiveServer) -> None:
    head = (
        "POST /api/runs HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
        "Content-Length: 1000\r\n\r\n"
    )
    assert raw_request(server, head).startswith(b"HTTP/1.1 401 ")


def test_chunked_oversize_body_is_413(server: LiveServer) -> None:
    with server.client() as client:
        chunks = (b"x" * 16384 for _ in range(MAX_BODY_BYTES // 16384 + 2))
        response = client.post(
            "/api/runs", content=chunks, headers={"Content-Type": "application/json"}
        )
    assert response.status_code == 413
    assert response.json() == {
        "detail": f"request body too large: at most {MAX_BODY_BYTES} bytes are accepted"
    }


def test_body_at_the_limit_is_read(server: LiveServer) -> None:
    body = b'{"env": "gridworld", "condition": "pg", "env_kwargs": {"pad": "'
    body += b"x" * (MAX_BODY_BYTES - len(body) - 4) + b'"}}'
    assert len(body) <= MAX_BODY_BYTES
    with server.client() as client:
        response = client.post(
            "/api/runs", content=body, headers={"Content-Type": "application/json"}
        )
    assert response.status_code == 422  # read and parsed: the built-in env takes no kwargs
    assert "takes no env_kwargs" in response.json()["detail"]


def test_unauthenticated_malformed_json_is_401_not_422(anon: TestClient) -> None:
    response = anon.post(
        "/api/runs", content=b"{not json", headers={"Content-Type": "application/json"}
    )
    assert response.status_code == 401
    assert response.json() == {
        "detail": "sign in first: send 'Authorization: Bearer <your overseer token>'"
    }


def test_wrong_token_with_malformed_json_is_401(anon: TestClient) -> None:
    response = anon.post(
        "/api/proposals/1/decision",
        content=b"{not json",
        headers={"Content-Type": "application/json", "Authorization": "Bearer wrong-wrong-wrong"},
    )
    assert response.status_code == 401
    assert response.json() == {"detail": "invalid or revoked overseer token"}


def test_unauthenticated_form_post_goes_to_sign_in_unread(anon: TestClient) -> None:
    response = anon.post(
        "/runs", content=b"%%%not a form", headers={"Content-Type": "multipart/form-data"}
    )
    assert response.status_code == 303
    assert response.headers["location"] == "/signin?next=/runs"


def test_signed_in_form_post_still_works(anon: TestClient) -> None:
    csrf = sign_in(anon)
    response = anon.post("/runs", data={"csrf_token": csrf, "env": "gridworld", "condition": "pg"})
    assert response.status_code == 303
    assert response.headers["location"] == "/runs/1"


@pytest.mark.parametrize("path", ["/runs", "/signin", "/runs/1", "/compare?runs=1", "/docs"])
def test_every_page_refuses_to_be_framed(anon: TestClient, db_url: str, path: str) -> None:
    sign_in(anon)
    add_run(db_url)
    response = anon.get(path)
    assert response.status_code == 200
    assert response.headers["content-security-policy"] == CONTENT_SECURITY_POLICY
    assert response.headers["x-frame-options"] == "DENY"


@pytest.mark.parametrize("path", ["/healthz", "/api/runs", "/runs/99"])
def test_errors_and_api_answers_carry_the_headers_too(anon: TestClient, path: str) -> None:
    response = anon.get(path)
    assert response.headers["content-security-policy"] == CONTENT_SECURITY_POLICY
    assert response.headers["x-frame-options"] == "DENY"


def test_an_unhandled_error_carries_the_headers_too(db_url: str, monkeypatch) -> None:  # noqa: ANN001
    """The 500 of an error no route handled came from outside the guard, without them."""

    def broken(*args: object) -> None:
        raise RuntimeError("secret internals")

    monkeypatch.setattr("app.services.runs.list_runs", broken)
    app = create_app(Settings(database_url=db_url, token=TOKEN))
    with TestClient(app, raise_server_exceptions=False) as c:
        response = c.get("/api/runs", headers={"Authorization": f"Bearer {TOKEN}"})
    assert response.status_code == 500
    assert response.headers["content-security-policy"] == CONTENT_SECURITY_POLICY
    assert response.headers["x-content-type-options"] == "nosniff"


def test_the_policy_allows_only_this_origin_and_no_inline_script() -> None:
    policy = dict(part.strip().split(" ", 1) for part in CONTENT_SECURITY_POLICY.split(";"))
    assert policy["default-src"] == "'self'"
    assert policy["frame-ancestors"] == "'none'"
    assert "unsafe-inline" not in CONTENT_SECURITY_POLICY
    assert "script-src" not in policy  # default-src 'self' holds for scripts


@pytest.mark.parametrize("path", ["/runs", "/signin", "/runs/1", "/compare?runs=1", "/docs"])
def test_no_page_has_an_inline_script_or_handler(anon: TestClient, db_url: str, path: str) -> None:
    """`default-src 'self'` refuses them: `run.html`'s inline `onsubmit` would not have run."""
    sign_in(anon)
    add_run(db_url, status="running")
    page = BeautifulSoup(anon.get(path).text, "html.parser")
    inline = [str(s)[:80] for s in page.find_all("script") if not s.get("src")]
    handlers = [
        (tag.name, name) for tag in page.find_all(True) for name in tag.attrs
        if name.startswith("on")
    ]  # fmt: skip
    assert (inline, handlers) == ([], [])


def test_strangers_stream_answer_is_the_same_for_every_id(anon: TestClient, db_url: str) -> None:
    existing = add_run(db_url)
    answers = {
        (r.status_code, r.text, r.headers.get("location"))
        for r in (anon.get(f"/runs/{run_id}/stream") for run_id in (existing, 999, 2**63))
    }
    assert answers == {(401, "sign in first", None)}


@pytest.mark.browser
@pytest.mark.slow
def test_pages_work_under_the_policy_in_chromium(server: LiveServer) -> None:
    """In Chromium under the CSP: the docs start (their script is a file now), the cancel
    button asks first (its handler is in app.js now), and nothing the pages do is refused."""
    from playwright.sync_api import expect, sync_playwright

    run_id = add_run(server.db_url, status="running")
    refused: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path="/usr/bin/chromium", args=["--no-sandbox", "--disable-gpu"]
        )
        try:
            page = browser.new_page()
            page.on(
                "console",
                lambda m: refused.append(m.text) if "Content Security Policy" in m.text else None,
            )
            page.goto(f"{server.url}/signin?next=/docs")
            page.fill("input[name=token]", TOKEN)
            page.click("button[type=submit]")
            expect(page.locator(".opblock").first).to_be_visible(timeout=30_000)
            page.goto(f"{server.url}/runs/{run_id}")
            asked: list[str] = []
            answers = [False, True]  # no, then yes

            def answer(dialog) -> None:  # noqa: ANN001 - a Playwright dialog
                asked.append(dialog.message)
                dialog.accept() if answers.pop(0) else dialog.dismiss()

            page.on("dialog", answer)
            page.click("#cancel-run button")
            assert asked == [f"Cancel run {run_id}? Its labels and metrics are kept."]
            expect(page.locator("#cancel-run")).to_have_count(1)
            page.click("#cancel-run button")
            page.wait_for_url(f"**/runs/{run_id}")
            expect(page.locator("#cancel-run")).to_have_count(0)
        finally:
            browser.close()
    assert refused == []
