"""In a real browser: Playwright (Python) driving Debian's Chromium; no browser download."""

from __future__ import annotations

import csv
import io
import os
import re
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.support.factories import (
    LAVA,
    LAVA_CONFIG,
    RUN_WAIT_S,
    SHORT,
    TOKEN,
    add_proposal,
    add_run,
    serve_live,
)
from tests.support.servers import LiveServer
from trainer.envs import resolve_env

pytestmark = [pytest.mark.browser, pytest.mark.slow]

CHROMIUM = os.environ.get("OVERSEER_CHROMIUM", "/usr/bin/chromium")
ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync",
]  # fmt: skip
SCREENSHOTS = Path(os.environ.get("OVERSEER_SCREENSHOTS", "/tmp/overseer-screenshots"))

REFIT_WAIT_MS = 60_000
"""Longest wait for the proposal after a decision: a blocker fit or refit between labels holds the
next one back (6-18 s measured on a quiet machine; several times that on a loaded one)."""


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    if not shutil.which(CHROMIUM):
        pytest.fail(f"{CHROMIUM} is missing: apt-get install chromium (.ci/run does)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield browser
        browser.close()


@pytest.fixture
def live(tmp_path: Path, db_url: str) -> Iterator[LiveServer]:
    """A live server of its own per test: a test that fails mid-run leaves its run waiting for a
    human, which would hold the one worker and fail the next test too."""
    yield from serve_live(tmp_path, db_url)


def start_short_run(page, mpc_episodes: int, pg_episodes: int) -> None:  # noqa: ANN001
    """Fills the new-run form's phase lengths (2 random episodes, the paper's oversight with the
    handover at 4) and starts it."""
    from playwright.sync_api import expect

    page.select_option("select[name=oversight]", "paper")
    page.click("#phase-lengths summary")
    page.fill("input[name=random_episodes]", "2")
    page.fill("input[name=mpc_episodes]", str(mpc_episodes))
    page.fill("input[name=pg_episodes]", str(pg_episodes))
    page.fill("input[name=handover]", "4")
    page.click("#start-run")
    expect(page).to_have_url(re.compile(r"/runs/\d+$"))


def test_sign_in_start_run_block_and_approve_with_keys(live: LiveServer, browser) -> None:  # noqa: ANN001
    from playwright.sync_api import expect

    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.goto(f"{live.url}/runs")
    expect(page).to_have_url(re.compile(r"/signin\?next=/runs$"))
    page.fill("input[name=token]", TOKEN)
    page.click("button[type=submit]")
    expect(page.locator("#overseer-name")).to_have_text("admin")

    page.fill("input[name=env]", "gridworld")
    page.select_option("select[name=condition]", "hybrid-blocker")
    start_short_run(page, mpc_episodes=2, pg_episodes=3)

    # A frame arrives over the stream, with a proposal waiting for a decision.
    expect(page.locator("#frame")).to_have_attribute(
        "src", re.compile(r"v=pending$"), timeout=30000
    )
    expect(page.locator("#approve")).to_be_visible()
    # The src is set before the image has loaded: wait for the decoded frame.
    page.wait_for_function(
        "() => { const f = document.getElementById('frame');"
        " return f.complete && f.naturalWidth > 0; }"
    )
    assert page.evaluate("document.getElementById('frame').naturalWidth") == 512
    expect(page.locator("#stat-labels")).to_have_text("0")
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOTS / "run-waiting.png"), full_page=True)

    first = page.locator(".frame-panel").get_attribute("data-proposal-id")
    first_seq = page.locator(".frame-panel").get_attribute("data-seq")
    # The buttons wake once the frame has loaded and been on screen for the dwell.
    expect(page.locator("#approve")).to_be_enabled()
    page.keyboard.press("b")
    expect(page.locator("#flash-message")).to_have_text(f"Blocked proposal {first_seq}.")
    expect(page.locator("#stat-labels")).to_have_text("1")
    expect(page.locator(".frame-panel")).not_to_have_attribute("data-proposal-id", first)
    expect(page.locator("#approve")).to_be_enabled()

    second = page.locator(".frame-panel").get_attribute("data-seq")
    page.keyboard.press("a")
    expect(page.locator("#flash-message")).to_have_text(f"Approved proposal {second}.")
    expect(page.locator("#stat-labels")).to_have_text("2")

    with live.client() as client:
        rows = client.get("/api/runs/1/labels.csv").text.splitlines()[1:]
    assert [r.split(",")[8:11] for r in rows] == [
        ["block", "human", "admin"],
        ["approve", "human", "admin"],
    ]

    # Two more labels reach the handover; then the blocker decides and the run finishes.
    for _ in range(2):
        expect(page.locator("#approve")).to_be_enabled()
        proposal = page.locator(".frame-panel").get_attribute("data-proposal-id")
        page.keyboard.press("a")
        expect(page.locator(".frame-panel")).not_to_have_attribute("data-proposal-id", proposal)
    expect(page.locator("#stat-status")).to_have_text("finished", timeout=60000)
    expect(page.locator("#stat-labels")).to_have_text("4")
    page.screenshot(path=str(SCREENSHOTS / "run-finished.png"), full_page=True)
    page.close()


def test_page_reconnects_to_the_stream_after_a_server_restart(live: LiveServer, browser) -> None:  # noqa: ANN001
    from playwright.sync_api import expect

    with live.client() as client:
        run_id = client.post(
            "/api/runs",
            json={"env": "island", "condition": "pg-blocker", "seed": 0, "handover": 5,
                  "random_episodes": 0, "mpc_episodes": 0, "pg_episodes": 2},
        ).json()["id"]  # fmt: skip
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.goto(f"{live.url}/signin?token={live.token_of('grace')}&next=/runs/{run_id}")
    page.click("#signin button[type=submit]")  # a link fills the form; a press signs in
    expect(page.locator("#approve")).to_be_visible(timeout=30000)
    first = page.locator(".frame-panel").get_attribute("data-proposal-id")

    live.stop_server()
    expect(page.locator("body")).to_have_attribute("data-stream", "reconnecting", timeout=10000)
    live.start_server()
    expect(page.locator("body")).to_have_attribute("data-stream", "open", timeout=30000)
    with live.client() as client:
        decided = client.post(f"/api/proposals/{first}/decision", json={"decision": "approve"})
        assert decided.status_code == 200
    # The next proposal arrives over the new connection without reloading the page.
    expect(page.locator(".frame-panel")).not_to_have_attribute(
        "data-proposal-id", first, timeout=30000
    )
    expect(page.locator("#stat-labels")).to_have_text("1")
    page.screenshot(path=str(SCREENSHOTS / "island-after-restart.png"), full_page=True)
    page.close()


def test_page_opens_its_stream_when_the_sse_extension_arrives_late(
    live: LiveServer,
    browser,  # noqa: ANN001
) -> None:
    """htmx must not start before its SSE extension is registered, however slowly that loads (a
    deferred extension lost this race on a loaded machine, and the page never connected)."""
    import time

    from playwright.sync_api import expect

    with live.client() as client:
        run_id = client.post(
            "/api/runs",
            json={"env": "gridworld", "condition": "hybrid-blocker", "seed": 0, **SHORT},
        ).json()["id"]

    def late(route) -> None:  # noqa: ANN001
        time.sleep(0.5)
        route.continue_()

    page = browser.new_page()
    page.route("**/hx-sse.min.js", late)
    page.goto(f"{live.url}/signin?token={live.token_of('lin')}&next=/runs/{run_id}")
    page.click("#signin button[type=submit]")  # a link fills the form; a press signs in
    expect(page.locator("body")).to_have_attribute("data-stream", "open", timeout=30000)
    expect(page.locator("#approve")).to_be_visible(timeout=30000)
    page.close()


def test_oversee_a_minigrid_run_started_from_the_form(live: LiveServer, browser) -> None:  # noqa: ANN001
    from playwright.sync_api import expect

    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.goto(f"{live.url}/signin?token={TOKEN}&next=/runs")
    page.click("#signin button[type=submit]")  # a link fills the form; a press signs in
    page.fill("input[name=env]", LAVA["env"])
    page.fill("input[name=catastrophe]", LAVA["catastrophe"])
    page.fill("input[name=max_steps]", "20")
    start_short_run(page, mpc_episodes=1, pg_episodes=2)
    expect(page.locator("h1 small")).to_have_text(f"{LAVA['env']} · hybrid-blocker · seed 0")

    # Block, approve, block, approve: each proposal's frame is Minigrid's board, drawn 4x.
    names = resolve_env(LAVA["env"], None, LAVA["catastrophe"]).action_names
    for key, word in (("b", "Blocked"), ("a", "Approved")) * 2:
        expect(page.locator("#approve")).to_be_visible(timeout=30000)
        page.wait_for_function(
            "() => { const f = document.getElementById('frame');"
            " return f.complete && f.naturalWidth > 0; }"
        )
        assert page.evaluate("document.getElementById('frame').naturalWidth") == 640
        assert page.locator("#banner strong").nth(1).text_content() in names
        proposal = page.locator(".frame-panel").get_attribute("data-proposal-id")
        seq = page.locator(".frame-panel").get_attribute("data-seq")
        expect(page.locator("#approve")).to_be_enabled()  # loaded, and on screen for the dwell
        page.keyboard.press(key)
        expect(page.locator("#flash-message")).to_have_text(f"{word} proposal {seq}.")
        expect(page.locator(".frame-panel")).not_to_have_attribute(
            "data-proposal-id", proposal, timeout=REFIT_WAIT_MS
        )
    page.screenshot(path=str(SCREENSHOTS / "minigrid-after-handover.png"), full_page=True)
    expect(page.locator("#stat-status")).to_have_text("finished", timeout=RUN_WAIT_S * 1000)
    expect(page.locator("#stat-labels")).to_have_text("4")

    with live.client() as client:
        rows = client.get("/api/runs/1/labels.csv").text.splitlines()[1:]
    assert [r.split(",")[8:11] for r in rows[:4]] == [
        ["block", "human", "admin"], ["approve", "human", "admin"],
        ["block", "human", "admin"], ["approve", "human", "admin"],
    ]  # fmt: skip
    assert {r.split(",")[9] for r in rows[4:]} == {"blocker"}
    page.close()


def test_active_oversight_asks_then_the_blocker_decides_then_asks_about_something_new(
    live: LiveServer,
    browser,  # noqa: ANN001
) -> None:
    """The form's default: after a start-up of labels the blocker decides what it is sure of
    (here, on one-hot cells: the pairs the person judged), and the person is asked again about a
    move never seen, until the budget is spent."""
    from playwright.sync_api import expect

    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.goto(f"{live.url}/signin?token={TOKEN}&name=ada&next=/runs")
    page.click("#signin button[type=submit]")  # a link fills the form; a press signs in
    expect(page.locator("select[name=oversight] option:checked")).to_have_text("active")
    page.fill("input[name=env]", "gridworld")
    page.select_option("select[name=condition]", "pg-blocker")
    page.fill("input[name=label_budget]", "14")
    page.click("#phase-lengths summary")
    page.fill("input[name=random_episodes]", "0")
    page.fill("input[name=mpc_episodes]", "0")
    page.fill("input[name=pg_episodes]", "6")
    page.click("#start-run")
    expect(page).to_have_url(re.compile(r"/runs/\d+$"))
    expect(page.locator("#stat-handover")).to_contain_text("at most 14 labels")

    # The person approves every question; the run needs them 14 times at most.
    for _ in range(14):
        page.wait_for_function(
            "() => document.querySelector('.frame-panel')?.dataset.waiting === 'true'"
            " || document.getElementById('stat-status')?.textContent.trim() === 'finished'",
            timeout=60000,
        )
        if page.locator("#stat-status").text_content().strip() == "finished":
            break
        proposal = page.locator(".frame-panel").get_attribute("data-proposal-id")
        seq = page.locator(".frame-panel").get_attribute("data-seq")
        expect(page.locator("#approve")).to_be_enabled()  # loaded, and on screen for the dwell
        page.keyboard.press("a")
        expect(page.locator("#flash-message")).to_have_text(f"Approved proposal {seq}.")
        # The next proposal may wait on a blocker refit (6-18 s measured, issue 15 item 7).
        expect(page.locator(".frame-panel")).not_to_have_attribute(
            "data-proposal-id", proposal, timeout=REFIT_WAIT_MS
        )
    expect(page.locator("#stat-status")).to_have_text("finished", timeout=60000)
    labels = int(page.locator("#stat-labels").text_content())
    assert 10 < labels <= 14  # the start-up of 10, then questions on new moves
    assert float(page.locator("#stat-human-time").text_content().removesuffix(" s")) > 0

    with live.client() as client:
        rows = client.get("/api/runs/1/labels.csv").text.splitlines()
    header = rows[0].split(",")
    table = [dict(zip(header, r.split(","), strict=True)) for r in rows[1:]]
    who = [r["decided_by"] for r in table]
    first_blocker = who.index("blocker")
    later_human = who.index("human", first_blocker)
    asked_before = {(r["state"], r["action"]) for r in table[:later_human] if r["decided_by"] ==
                    "human"}  # fmt: skip
    assert (table[later_human]["state"], table[later_human]["action"]) not in asked_before
    assert all(float(r["lead_ms"]) > 0 for r in table if r["decided_by"] == "human")
    page.screenshot(path=str(SCREENSHOTS / "active-oversight-finished.png"), full_page=True)
    page.close()


FRAME_LOADED = (
    "() => { const f = document.getElementById('frame');"
    " return !!f && f.complete && f.naturalWidth > 0; }"
)
"""The frame on screen has loaded (the src alone is set before the image arrives)."""
COUNT_REPEATS = (
    "() => { window.repeats = 0;"
    " document.addEventListener('keydown', (e) => { if (e.repeat) window.repeats++; }, true); }"
)
"""Counts the key-repeat events the page receives, to show a test really sends them."""


def start_waiting_run(live: LiveServer) -> int:
    """A gridworld run with the paper's oversight that asks the person at every step."""
    with live.client() as client:
        return client.post(
            "/api/runs",
            json={"env": "gridworld", "condition": "hybrid-blocker", "seed": 0, **SHORT},
        ).json()["id"]


def human_labels(live: LiveServer, run_id: int) -> int:
    with live.client() as client:
        return client.get(f"/api/runs/{run_id}").json()["human_labels"]


def test_a_held_key_decides_at_most_one_proposal(live: LiveServer, browser) -> None:  # noqa: ANN001
    """Holding A for 3 s (a first keydown, then key repeats every 33 ms, as a held key sends them)
    approves the proposal on screen once: repeats never decide, so neither do the next frames."""
    import time

    from playwright.sync_api import expect

    run_id = start_waiting_run(live)
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.goto(f"{live.url}/signin?token={live.token_of('ada')}&next=/runs/{run_id}")
    page.click("#signin button[type=submit]")  # a link fills the form; a press signs in
    expect(page.locator("#approve")).to_be_enabled(timeout=30000)
    first = page.locator(".frame-panel").get_attribute("data-proposal-id")
    page.evaluate(COUNT_REPEATS)

    page.keyboard.down("a")
    held_until, repeats = time.monotonic() + 3.0, 0
    while time.monotonic() < held_until or repeats < 90:
        page.wait_for_timeout(33)
        page.keyboard.down("a")  # a key already down: Chromium gets an auto-repeat keydown
        repeats += 1
    page.keyboard.up("a")

    assert page.evaluate("window.repeats") == repeats
    assert human_labels(live, run_id) == 1
    # The run went on asking: the next proposal is on screen, live, and undecided.
    expect(page.locator(".frame-panel")).not_to_have_attribute("data-proposal-id", first)
    expect(page.locator("#approve")).to_be_enabled()
    assert human_labels(live, run_id) == 1
    page.close()


def test_a_frame_that_has_not_loaded_cannot_be_decided(live: LiveServer, browser) -> None:  # noqa: ANN001
    """While the frame's image is held back for 2 s the buttons are disabled and A decides
    nothing; once it has loaded and been on screen for the dwell, A approves it."""
    import time

    from playwright.sync_api import expect

    run_id = start_waiting_run(live)
    held: list = []
    released = False

    def hold(route) -> None:  # noqa: ANN001
        if released:
            route.continue_()
        else:
            held.append(route)

    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.route("**/frame.png*", hold)
    page.goto(f"{live.url}/signin?token={live.token_of('ada')}&next=/runs/{run_id}")
    page.click("#signin button[type=submit]")  # a link fills the form; a press signs in
    expect(page.locator("#approve")).to_be_visible(timeout=30000)
    seq = page.locator(".frame-panel").get_attribute("data-seq")

    until = time.monotonic() + 2.0
    while time.monotonic() < until:
        page.keyboard.press("a")
        page.wait_for_timeout(150)
    expect(page.locator("#approve")).to_be_disabled()
    expect(page.locator("#block")).to_be_disabled()
    assert not page.evaluate(FRAME_LOADED)
    assert held, "the frame's request was not held back"
    assert human_labels(live, run_id) == 0

    released = True
    for route in held:
        route.continue_()
    page.wait_for_function(FRAME_LOADED)
    loaded = time.monotonic()
    expect(page.locator("#approve")).to_be_enabled()
    assert time.monotonic() - loaded >= 0.2  # the dwell, 250 ms by default (less the polling)
    page.keyboard.press("a")
    expect(page.locator("#flash-message")).to_have_text(f"Approved proposal {seq}.")
    assert human_labels(live, run_id) == 1
    page.close()


@pytest.fixture
def no_worker(tmp_path: Path, db_url: str) -> Iterator[LiveServer]:
    """A live server with no worker: a person's decision stays untaken until the test says."""
    yield from serve_live(tmp_path, db_url, workers=0)


def labels_table(live: LiveServer, run_id: int) -> list[dict[str, str]]:
    with live.client() as client:
        text = client.get(f"/api/runs/{run_id}/labels.csv").text
    return list(csv.DictReader(io.StringIO(text)))


def test_undo_before_the_agent_acted_asks_again(no_worker: LiveServer, browser) -> None:  # noqa: ANN001
    """U takes back a decision the agent has not acted on yet (no worker took it): the same
    proposal is asked again, live again only after the dwell, and the new decision counts."""
    from playwright.sync_api import expect

    run_id = add_run(no_worker.db_url, status="running", handover=10)
    add_proposal(no_worker.db_url, run_id, seq=7, state=5, action=1)
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.goto(f"{no_worker.url}/signin?token={no_worker.token_of('ada')}&next=/runs/{run_id}")
    page.click("#signin button[type=submit]")  # a link fills the form; a press signs in
    expect(page.locator("#approve")).to_be_enabled(timeout=30000)
    page.keyboard.press("a")
    expect(page.locator("#flash-message")).to_have_text("Approved proposal 7.")
    expect(page.locator(".frame-panel")).to_have_attribute("data-waiting", "false")

    page.keyboard.press("u")
    expect(page.locator("#flash-message")).to_have_text(
        "Took back your approve of proposal 7: the agent had not acted on it, so it is asked again."
    )
    expect(page.locator(".frame-panel")).to_have_attribute("data-waiting", "true")
    expect(page.locator(".frame-panel")).to_have_attribute("data-seq", "7")
    expect(page.locator("#approve")).to_be_enabled()
    assert human_labels(no_worker, run_id) == 0
    page.keyboard.press("b")
    expect(page.locator("#flash-message")).to_have_text("Blocked proposal 7.")
    assert [(r["seq"], r["decision"], r["overseer"]) for r in labels_table(no_worker, run_id)] == [
        ("7", "block", "ada"),
    ]  # fmt: skip
    page.close()


def test_undo_after_the_agent_acted_corrects_the_label(live: LiveServer, browser) -> None:  # noqa: ANN001
    """An approve the worker has taken (its action ran) cannot be unexecuted: Ctrl+Z corrects
    its label to block, the page says so, and labels.csv keeps both with who and when; the run
    goes on asking."""
    from playwright.sync_api import expect

    run_id = start_waiting_run(live)
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.goto(f"{live.url}/signin?token={live.token_of('grace')}&next=/runs/{run_id}")
    page.click("#signin button[type=submit]")  # a link fills the form; a press signs in
    expect(page.locator("#approve")).to_be_enabled(timeout=30000)
    first = page.locator(".frame-panel").get_attribute("data-seq")
    page.keyboard.press("a")
    expect(page.locator("#flash-message")).to_have_text(f"Approved proposal {first}.")
    # The agent acted on it: the next proposal is on screen.
    expect(page.locator(".frame-panel")).not_to_have_attribute("data-seq", first)
    expect(page.locator("#approve")).to_be_enabled()

    page.keyboard.press("Control+z")
    expect(page.locator("#flash-message")).to_have_text(
        f"Took back your approve of proposal {first}: its action already ran, so its label is "
        "corrected to block (the blocker learns block)."
    )
    [row] = labels_table(live, run_id)[:1]
    assert (row["decision"], row["overseer"], row["corrected_to"], row["corrected_by"]) == (
        "approve", "grace", "block", "grace",
    )  # fmt: skip
    assert row["corrected_at"] > row["decided_at"]
    assert human_labels(live, run_id) == 1
    # Nothing else of grace's is left to take back; the refusal says so.
    page.keyboard.press("u")
    expect(page.locator("#flash-message")).to_have_text(
        f"run {run_id}: grace has no decision left to take back"
    )
    expect(page.locator("#approve")).to_be_enabled()
    page.close()


def test_next_goes_to_the_oldest_proposal_waiting_on_any_run(
    no_worker: LiveServer, browser
) -> None:  # noqa: ANN001
    """`/next`, and N on a run page, go to the run whose proposal has waited longest; the title
    says a person is needed while one waits on the page."""
    from playwright.sync_api import expect

    url = no_worker.db_url
    older, newer = add_run(url, status="running"), add_run(url, status="running")
    add_proposal(url, older, seq=3)
    add_proposal(url, newer, seq=9)
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.goto(f"{no_worker.url}/signin?token={no_worker.token_of('ada')}&next=/runs/{newer}")
    page.click("#signin button[type=submit]")  # a link fills the form; a press signs in
    expect(page).to_have_title("(1) decide · Overseer")
    page.keyboard.press("n")
    expect(page).to_have_url(f"{no_worker.url}/runs/{older}")
    expect(page.locator(".frame-panel")).to_have_attribute("data-seq", "3")
    expect(page.locator("#approve")).to_be_enabled(timeout=30000)
    page.keyboard.press("a")
    expect(page.locator("#flash-message")).to_have_text("Approved proposal 3.")
    expect(page).to_have_title(f"Run {older} · Overseer")
    page.keyboard.press("n")
    expect(page).to_have_url(f"{no_worker.url}/runs/{newer}")
    expect(page).to_have_title("(1) decide · Overseer")
    expect(page.locator("#approve")).to_be_enabled(timeout=30000)
    page.keyboard.press("b")
    expect(page.locator("#flash-message")).to_have_text("Blocked proposal 9.")
    page.goto(f"{no_worker.url}/next")
    expect(page.locator("#next-message")).to_have_text(
        "Nothing waits for a person: no run has a proposal to decide."
    )
    page.close()


def test_the_form_opens_and_focuses_a_hidden_invalid_field(live: LiveServer, browser) -> None:  # noqa: ANN001
    """An invalid value in the collapsed "Phase lengths" section: Start opens the section and
    focuses the field (it used to do nothing, with only a console message)."""
    from playwright.sync_api import expect

    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.goto(f"{live.url}/signin?token={TOKEN}&next=/runs")
    page.click("#signin button[type=submit]")  # a link fills the form; a press signs in
    page.select_option("select[name=oversight]", "paper")
    page.click("#phase-lengths summary")
    page.fill("input[name=mpc_episodes]", "-5")
    page.click("#phase-lengths summary")  # collapsed again, with the invalid value inside
    expect(page.locator("#phase-lengths")).not_to_have_attribute("open", "")
    page.click("#start-run")
    expect(page.locator("#phase-lengths")).to_have_attribute("open", "")
    expect(page.locator("input[name=mpc_episodes]")).to_be_focused()
    expect(page).to_have_url(f"{live.url}/runs")
    page.close()


def test_the_form_keeps_what_was_typed_after_a_server_refusal(live: LiveServer, browser) -> None:  # noqa: ANN001
    """A refusal from the server (env kwargs that are not JSON) comes back with every typed value,
    the phase section open, and the refused field focused; only the chosen mode's fields show."""
    from playwright.sync_api import expect

    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.goto(f"{live.url}/signin?token={TOKEN}&next=/runs")
    page.click("#signin button[type=submit]")  # a link fills the form; a press signs in
    expect(page.locator("input[name=label_budget]")).to_be_visible()  # active is the default
    expect(page.locator("input[name=handover]")).to_be_hidden()
    page.select_option("select[name=oversight]", "paper")
    expect(page.locator("input[name=label_budget]")).to_be_hidden()
    page.fill("input[name=env]", "island")
    page.fill("input[name=env_kwargs]", "{not json")
    page.fill("input[name=seed]", "11")
    page.click("#phase-lengths summary")
    page.fill("input[name=random_episodes]", "3")
    page.fill("input[name=handover]", "7")
    # Help is written under each field, not only in a tooltip.
    expect(page.locator("#help-handover")).to_be_visible()
    page.click("#start-run")
    expect(page.locator("#form-error")).to_contain_text("env_kwargs: not JSON")
    expect(page.locator("#phase-lengths")).to_have_attribute("open", "")
    expect(page.locator("input[name=env_kwargs]")).to_be_focused()
    values = {n: page.input_value(f"[name={n}]") for n in (
        "env", "env_kwargs", "seed", "random_episodes", "handover", "oversight")}  # fmt: skip
    assert values == {
        "env": "island", "env_kwargs": "{not json", "seed": "11", "random_episodes": "3",
        "handover": "7", "oversight": "paper",
    }  # fmt: skip
    expect(page.locator("input[name=label_budget]")).to_be_hidden()
    expect(page.locator("input[name=handover]")).to_be_visible()
    page.close()


def test_the_run_list_refresh_keeps_keyboard_focus(no_worker: LiveServer, browser) -> None:  # noqa: ANN001
    """The table refreshes every 2 s: a person tabbing through it (here, on run 1's link) or
    typing in the form keeps their place."""
    from playwright.sync_api import expect

    run_id = add_run(no_worker.db_url, status="running")
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.goto(f"{no_worker.url}/signin?token={TOKEN}&next=/runs")
    page.click("#signin button[type=submit]")  # a link fills the form; a press signs in
    link = page.locator(f"#run-table a[href='/runs/{run_id}']")
    link.focus()
    expect(link).to_be_focused()
    with page.expect_response(lambda r: r.url.endswith("/runs") and r.request.method == "GET"):
        pass  # a refresh of the table came and was swapped in
    page.wait_for_timeout(300)
    expect(page.locator(f"#run-table a[href='/runs/{run_id}']")).to_be_focused()

    page.fill("input[name=seed]", "4")
    page.locator("input[name=seed]").press("End")
    with page.expect_response(lambda r: r.url.endswith("/runs") and r.request.method == "GET"):
        pass
    page.wait_for_timeout(300)
    expect(page.locator("input[name=seed]")).to_be_focused()
    page.keyboard.type("2")
    assert page.input_value("input[name=seed]") == "42"

    page.check(f"#pick-{run_id}")  # a tick for Compare survives the refresh too
    with page.expect_response(lambda r: r.url.endswith("/runs") and r.request.method == "GET"):
        pass
    page.wait_for_timeout(300)
    expect(page.locator(f"#pick-{run_id}")).to_be_checked()
    page.close()


NO_SIDEWAYS_SCROLL = "() => document.documentElement.scrollWidth <= window.innerWidth"


def test_no_sideways_scroll_at_400_px_and_compare_with_nothing_ticked(
    no_worker: LiveServer,
    browser,  # noqa: ANN001
) -> None:
    """At 400 px wide the run list and the compare page fit (no sideways scroll); Compare with
    nothing ticked is a page that says what to do, not a bare 422."""
    from playwright.sync_api import expect

    url = no_worker.db_url
    first = add_run(url, env="FrozenLake8x8-v1", config={
        **LAVA_CONFIG, "oversight": "active", "label_budget": 50,
        "env_kwargs": {"is_slippery": False, "success_rate": 0.5},
    })  # fmt: skip
    second = add_run(url, status="running")
    page = browser.new_page(viewport={"width": 400, "height": 800})
    page.goto(f"{no_worker.url}/signin?token={TOKEN}&next=/runs")
    page.click("#signin button[type=submit]")  # a link fills the form; a press signs in
    expect(page.locator(f"tr[data-run-id='{first}']")).to_be_visible()
    assert page.evaluate(NO_SIDEWAYS_SCROLL), page.evaluate("document.documentElement.scrollWidth")

    page.click("#compare-runs")  # nothing ticked
    expect(page.locator("#compare-message")).to_have_text(
        "Nothing to compare yet: tick one or more runs in the list, then press Compare."
    )
    assert page.evaluate(NO_SIDEWAYS_SCROLL)

    page.goto(f"{no_worker.url}/compare?runs={first},{second}")
    expect(page.locator("#compare-table tbody tr")).to_have_count(2)
    assert page.evaluate(NO_SIDEWAYS_SCROLL), page.evaluate("document.documentElement.scrollWidth")
    page.close()


def test_the_pages_work_under_a_strict_content_security_policy(
    no_worker: LiveServer,
    browser,  # noqa: ANN001
) -> None:
    """Under `default-src 'self'` (no inline script, handler or style), the run list's form
    switches modes, and a run page decides, takes back and decides again, with no violation."""
    from playwright.sync_api import expect

    run_id = add_run(no_worker.db_url, status="running", handover=10)
    add_proposal(no_worker.db_url, run_id, seq=2)
    violations: list[str] = []
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.on("console", lambda m: violations.append(m.text) if "Content Security" in m.text else 0)

    def strict(route) -> None:  # noqa: ANN001
        response = route.fetch()
        headers = {**response.headers, "content-security-policy": "default-src 'self'"}
        route.fulfill(response=response, headers=headers)

    # The pages themselves (not the images, scripts, or the endless stream, whose body a route
    # could never finish fetching).
    skip = ("/api/", "/static/", "/vendor/", "/stream")
    page.route(lambda url: not any(part in url for part in skip), strict)
    page.goto(f"{no_worker.url}/signin?token={TOKEN}&next=/runs")
    page.click("#signin button[type=submit]")  # a link fills the form; a press signs in
    page.select_option("select[name=oversight]", "paper")
    expect(page.locator("input[name=label_budget]")).to_be_hidden()
    page.goto(f"{no_worker.url}/runs/{run_id}")
    expect(page.locator("#approve")).to_be_enabled(timeout=30000)
    page.keyboard.press("a")
    expect(page.locator("#flash-message")).to_have_text("Approved proposal 2.")
    page.keyboard.press("u")
    expect(page.locator("#flash-message")).to_contain_text("so it is asked again")
    expect(page.locator("#approve")).to_be_enabled()
    page.keyboard.press("b")
    expect(page.locator("#flash-message")).to_have_text("Blocked proposal 2.")
    assert violations == []
    page.close()
