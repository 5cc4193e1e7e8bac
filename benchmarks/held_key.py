"""A held key and unloaded frames on the run page, in Chromium (issue 15's targets: a held A for
3 s decides at most one proposal; 0 approvals of a frame that had not loaded).

For each trial: a gridworld run that asks the person at every step; the A key held for 3 s (a
keydown, then Chromium's auto-repeat keydowns every 33 ms); then A pressed afresh every 20 ms
from each new frame's arrival until it is decided, recording for each decision whether its
frame had loaded when the deciding press went out, and the times swap -> loaded -> live.

    .venv/bin/python benchmarks/held_key.py --trials 2 --frames 10
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.support.servers import LiveServer  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking"]
PROBE = """() => {
  window.submits = [];
  // After app.js's own capture listener, which stops the submits it refuses: this sees only
  // the decisions that were sent.
  document.addEventListener('submit', () => {
    const f = document.getElementById('frame');
    window.submits.push({loaded: !!f && f.complete && f.naturalWidth > 0, t: performance.now()});
  }, true);
}"""


def state(page) -> dict:  # noqa: ANN001
    return page.evaluate(
        "() => { const p = document.querySelector('.frame-panel'),"
        " f = document.getElementById('frame'), b = document.getElementById('approve');"
        " return {id: p && p.dataset.proposalId, waiting: p && p.dataset.waiting === 'true',"
        " loaded: !!f && f.complete && f.naturalWidth > 0, live: !!b && !b.disabled,"
        " t: performance.now()}; }"
    )


def trial(browser, frames: int) -> dict:  # noqa: ANN001
    from playwright.sync_api import expect

    with tempfile.TemporaryDirectory() as tmp:
        live = LiveServer(Path(tmp))
        live.start_server()
        live.start_worker()
        try:
            with live.client() as client:
                run_id = client.post(
                    "/api/runs",
                    json={"env": "gridworld", "condition": "hybrid-blocker", "seed": 0,
                          "random_episodes": 20, "mpc_episodes": 0, "pg_episodes": 1},
                ).json()["id"]  # fmt: skip
            page = browser.new_page()
            page.goto(f"{live.url}/signin?token={live.token}&next=/runs/{run_id}")
            page.click("#signin button[type=submit]")  # a link fills the form; a press signs in
            expect(page.locator("#approve")).to_be_enabled(timeout=60000)
            labels = lambda: client_labels(live, run_id)  # noqa: E731

            page.keyboard.down("a")
            until, repeats = time.monotonic() + 3.0, 0
            while time.monotonic() < until:
                page.wait_for_timeout(33)
                page.keyboard.down("a")
                repeats += 1
            page.keyboard.up("a")
            page.wait_for_timeout(1000)
            held_decisions = labels()

            page.evaluate(PROBE)
            to_loaded, to_decided, presses = [], [], 0
            for _ in range(frames):
                first = state(page)
                while not first["waiting"]:
                    page.wait_for_timeout(5)
                    first = state(page)
                loaded_at = None
                while (now := state(page))["id"] == first["id"]:
                    if now["loaded"] and loaded_at is None:
                        loaded_at = now["t"]
                        to_loaded.append(loaded_at - first["t"])
                    page.keyboard.press("a")
                    presses += 1
                    page.wait_for_timeout(20)
                sent = page.evaluate("window.submits")
                if loaded_at is not None and sent:
                    to_decided.append(sent[-1]["t"] - loaded_at)
            sent = page.evaluate("window.submits")
            page.close()
            return {
                "repeats_sent": repeats,
                "held_3s_decisions": held_decisions,
                "fresh_presses": presses,
                "decisions_sent": len(sent),
                "decisions_of_unloaded_frames": sum(not d["loaded"] for d in sent),
                "first_seen_to_loaded_ms_median": round(statistics.median(to_loaded), 1),
                "loaded_to_decision_ms_median": round(statistics.median(to_decided), 1),
            }
        finally:
            live.stop()


def client_labels(live: LiveServer, run_id: int) -> int:
    with live.client() as client:
        return client.get(f"/api/runs/{run_id}").json()["human_labels"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=2)
    parser.add_argument("--frames", type=int, default=10)
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        results = [trial(browser, args.frames) for _ in range(args.trials)]
        browser.close()
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
