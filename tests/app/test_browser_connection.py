"""In Chromium: a page says in words that the server is away, and a decision made meanwhile is
delivered when the server is back, or refused in words (never dropped without a word)."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest

from app.services import decisions
from tests.app.conftest import fresh_database
from tests.app.test_browser import browser, start_waiting_run  # noqa: F401 - the fixture
from tests.support.factories import TOKEN, serve_live
from tests.support.servers import LiveServer

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture
def live(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[LiveServer]:
    """A server and a worker of its own per test, on SQLite (the page's side is the subject)."""
    yield from serve_live(tmp_path, fresh_database(request, "sqlite", tmp_path))


def open_waiting_run(live: LiveServer, browser):  # noqa: ANN001, ANN201, F811
    from playwright.sync_api import expect

    run_id = start_waiting_run(live)
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.goto(f"{live.url}/signin?next=/runs/{run_id}")
    page.fill("input[name=token]", TOKEN)
    page.click("button[type=submit]")
    expect(page.locator("#approve")).to_be_enabled(timeout=60000)
    proposal = page.locator(".frame-panel").get_attribute("data-proposal-id")
    return page, run_id, proposal


def labels(live: LiveServer, run_id: int) -> list[list[str]]:
    with live.client() as client:
        rows = client.get(f"/api/runs/{run_id}/labels.csv").text.splitlines()[1:]
    return [row.split(",")[8:11] for row in rows]


def test_a_lost_server_is_said_and_a_decision_meanwhile_is_delivered_on_its_return(
    live: LiveServer,
    browser,  # noqa: ANN001, F811
) -> None:
    from playwright.sync_api import expect

    page, run_id, proposal_id = open_waiting_run(live, browser)
    proposal = page.locator(".frame-panel").get_attribute("data-seq")  # the number the page shows
    note = page.locator("#connection")
    live.stop_server()
    expect(note).to_have_text("Connection lost, reconnecting…", timeout=15000)

    page.keyboard.press("a")
    expect(note).to_have_text(
        f"Connection lost, reconnecting. Your approve of proposal {proposal} is kept and will "
        "be sent when the server is back."
    )
    live.start_server()
    expect(note).to_have_text(
        f"The server is back: your approve of proposal {proposal} was delivered. "
        f"Approved proposal {proposal}.",
        timeout=30000,
    )
    assert labels(live, run_id) == [["approve", "human", "admin"]]
    # The stream is back too: the next proposal arrives without a reload.
    expect(page.locator(".frame-panel")).not_to_have_attribute(
        "data-proposal-id", proposal_id, timeout=60000
    )
    page.close()


def test_a_decision_made_while_away_that_the_server_refuses_is_refused_in_words(
    live: LiveServer,
    browser,  # noqa: ANN001, F811
) -> None:
    from playwright.sync_api import expect

    page, run_id, proposal_id = open_waiting_run(live, browser)
    proposal = page.locator(".frame-panel").get_attribute("data-seq")  # the number the page shows
    note = page.locator("#connection")
    live.stop_server()
    expect(note).to_have_text("Connection lost, reconnecting…", timeout=15000)
    page.keyboard.press("b")
    expect(note).to_contain_text(f"Your block of proposal {proposal} is kept")
    # Meanwhile another person's approve of it lands (their server was up).
    decisions.decide(live.db_url, int(proposal_id), decision="approve", overseer="grace")
    live.start_server()
    expect(note).to_have_text(
        re.compile(
            rf"^The server is back and refused your block of proposal {proposal}: "
            rf".*already decided.*$"
        ),
        timeout=30000,
    )
    assert labels(live, run_id) == [["approve", "human", "grace"]]
    page.close()


def test_a_page_whose_session_is_signed_out_elsewhere_says_signed_out(
    live: LiveServer,
    browser,  # noqa: ANN001, F811
) -> None:
    from playwright.sync_api import expect

    page, _, _ = open_waiting_run(live, browser)
    # The same person signs out in another tab (the same request, sent from this one): the
    # session ends, and this page's stream with it.
    csrf = page.locator("form.signout input[name=csrf_token]").get_attribute("value")
    status = page.evaluate(
        "async (csrf) => (await fetch('/signout', {method: 'POST', redirect: 'manual',"
        " body: new URLSearchParams({csrf_token: csrf})})).type",
        csrf,
    )
    assert status == "opaqueredirect"  # the 303 to /signin
    expect(page.locator("#connection")).to_have_text(
        "Signed out: this session has ended (signed out, revoked or expired). Sign in again",
        timeout=15000,
    )
    expect(page.locator("#approve")).to_be_disabled()
    page.close()
