"""In Chromium: the blocker's verdicts after the handover stream by without a layout jump, each
frame swapped in only once loaded, into a strip of recent verdicts that asks the server for no
image of its own; and a refusal (409) goes once the next frame is on screen."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlsplit

import pytest

from app.core.notify import notify_run
from tests.app.test_browser import FRAME_LOADED, browser  # noqa: F401 - the fixture
from tests.support.factories import add_proposal, add_run, add_verdict, serve_live
from tests.support.servers import LiveServer

pytestmark = [pytest.mark.browser, pytest.mark.slow]

VERDICTS_S = 5.0
"""How long the blocker decides in the first test: ten frames at the page's pace, and more
than the strip's eight."""
EVERY_S = 0.025
"""The blocker's pace there: 40 verdicts a second."""
SAMPLE_MS = 100
SAMPLE = """() => {
  const card = document.querySelector(".live-card").getBoundingClientRect();
  const shown = [...document.querySelectorAll(".frame-box img")].filter(
    (img) => getComputedStyle(img).visibility === "visible");
  return {
    box: [card.x, card.y, card.width, card.height, window.scrollY],
    shown: shown.map((img) => [new URL(img.src).pathname + new URL(img.src).search,
                               img.complete && img.naturalWidth > 0]),
  };
}"""
"""The card's box, and the frame(s) visible in the frame's box with whether each is complete."""
FRAME_ON_SCREEN = """() => {
  const f = document.getElementById("frame");
  return !!f && f.complete && f.naturalWidth > 0 && !document.querySelector(".frame-box .outgoing");
}"""
"""The newest frame is the one on screen: loaded, decoded and the one it replaces gone (a frame
loaded but not yet decoded stays hidden behind the one before it)."""
STRIP = """() => [...document.querySelectorAll("#verdict-strip .verdict")].map((li) => [
  li.querySelector("img").getAttribute("src"), li.querySelector("img").complete,
  li.querySelector("span").textContent])"""


@pytest.fixture
def no_worker(tmp_path: Path) -> Iterator[LiveServer]:
    """A live server on SQLite with no worker: the test writes the rows a worker would."""
    yield from serve_live(tmp_path, workers=0)


def blocker_deciding(
    url: str, run_id: int, stop: threading.Event
) -> tuple[list[int], threading.Thread]:
    """Stores a verdict every `EVERY_S` until `stop`, in a thread: their seqs, and the thread."""
    seqs: list[int] = []

    def loop() -> None:
        seq = 1
        while not stop.is_set():
            add_verdict(url, run_id, seq)
            notify_run(url, run_id)
            seqs.append(seq)
            seq += 1
            time.sleep(EVERY_S)

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    return seqs, thread


def sign_in(server: LiveServer, page, name: str, run_id: int) -> None:  # noqa: ANN001
    page.goto(f"{server.url}/signin?token={server.token_of(name)}&next=/runs/{run_id}")
    page.click("#signin button[type=submit]")  # a link fills the form; a press signs in


def path_of(url: str) -> str:
    parts = urlsplit(url)
    return f"{parts.path}?{parts.query}"


def test_verdicts_stream_without_a_layout_jump_or_a_frame_never_shown(
    no_worker: LiveServer,
    browser,  # noqa: ANN001, F811
) -> None:
    """Sampled every 100 ms through 5 s of the blocker's verdicts (40 a second): the card's box
    never changes, the frame on screen is always one complete image, every frame the page asked
    for was on screen, none twice, and the strip holds the last 8 that left the screen, newest
    first, as the very images the page had loaded."""
    from playwright.sync_api import expect

    url = no_worker.db_url
    run_id = add_run(url, status="running", blocker_active=True, phase="pg", handover=0)
    add_verdict(url, run_id, 0)
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    requested: list[str] = []
    page.on("request", lambda r: requested.append(path_of(r.url)) if "/frame.png" in r.url else 0)
    sign_in(no_worker, page, "ada", run_id)
    expect(page.locator("#banner")).to_have_text("The blocker is in control; watch its verdicts.")
    page.wait_for_function(FRAME_LOADED)
    expect(page.locator("body")).to_have_attribute("data-stream", "open", timeout=30000)

    stop = threading.Event()
    seqs, deciding = blocker_deciding(url, run_id, stop)
    samples = []
    try:
        until = time.monotonic() + VERDICTS_S
        while time.monotonic() < until:
            samples.append(page.evaluate(SAMPLE))
            page.wait_for_timeout(SAMPLE_MS)
    finally:
        stop.set()
        deciding.join()  # its last verdict stored: `seqs[-1]` is the newest
    # Sampled on while the stream catches up with the newest verdict (the frames before it are
    # shown for the pace too).
    newest = page.locator(".frame-panel")
    until = time.monotonic() + 15
    while newest.get_attribute("data-seq") != str(seqs[-1]) and time.monotonic() < until:
        samples.append(page.evaluate(SAMPLE))
        page.wait_for_timeout(SAMPLE_MS)
    expect(newest).to_have_attribute("data-seq", str(seqs[-1]))
    page.wait_for_function(FRAME_ON_SCREEN)
    samples.append(page.evaluate(SAMPLE))

    boxes = {tuple(s["box"]) for s in samples}
    assert len(boxes) == 1, boxes
    assert all(len(s["shown"]) == 1 and s["shown"][0][1] for s in samples), samples
    shown = list(dict.fromkeys(s["shown"][0][0] for s in samples))  # in order, each once
    assert len(shown) >= 8, shown  # the page kept pace (0.5 s a frame)
    assert len(requested) == len(set(requested)), requested  # no frame asked for twice
    assert set(requested) == set(shown), (requested, shown)  # and each one asked for was seen

    strip = page.evaluate(STRIP)
    assert [src for src, _, _ in strip] == shown[-2::-1][:8]
    assert all(complete for _, complete, _ in strip)
    steps = [int(words.split(" ")[1]) for _, _, words in strip]
    assert steps == sorted(steps, reverse=True) and len(set(steps)) == 8
    assert strip[0][2].endswith("blocked" if steps[0] % 3 == 0 else "approved")
    page.close()


def test_a_refusal_clears_when_the_next_frame_arrives(no_worker: LiveServer, browser) -> None:  # noqa: ANN001, F811
    """Two people on one proposal: ada decides first, grace's press is refused (409) and the page
    says why; the refusal stays while that proposal is on screen (its decided frame arrives) and
    goes once the next proposal's frame does."""
    from playwright.sync_api import expect

    url = no_worker.db_url
    run_id = add_run(url, status="running")
    first = add_proposal(url, run_id, seq=3, state=5, action=1)
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    held: list = []
    # grace's stream is held back, so her page still shows the proposal as waiting after ada's
    # decision (as it would for the moment the stream takes to bring it).
    page.route("**/runs/*/stream", held.append)
    sign_in(no_worker, page, "grace", run_id)
    expect(page.locator("#approve")).to_be_enabled(timeout=30000)
    with no_worker.client("ada") as ada:
        decided = ada.post(f"/api/proposals/{first}/decision", json={"decision": "block"})
    assert decided.status_code == 200, decided.text

    page.keyboard.press("a")
    refusal = "proposal 3 was already decided (block by ada)"  # the run's number, as shown
    expect(page.locator("#flash-message")).to_have_text(refusal)
    assert held, "the stream was not held back"
    for route in held:
        route.continue_()
    # The stream brings the same proposal, decided: the refusal is about it and stays.
    expect(page.locator(".frame-panel")).to_have_attribute("data-waiting", "false")
    expect(page.locator(".frame-panel")).to_have_attribute("data-verdict", "block")
    page.wait_for_timeout(500)
    expect(page.locator("#flash-message")).to_have_text(refusal)

    add_proposal(url, run_id, seq=4, state=6, action=2)
    notify_run(url, run_id)
    expect(page.locator(".frame-panel")).to_have_attribute("data-seq", "4")
    expect(page.locator("#flash-message")).to_have_count(0)
    expect(page.locator("#flash")).to_have_text("")
    page.close()
