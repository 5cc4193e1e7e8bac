"""Key press -> the next frame fully loaded, in Chromium (issue 15's target: p90 <= 80 ms).

One person, a gridworld run with the paper's oversight in its random phase (every step asks).
Each press of A is timed in the page, from its keydown to the `load` of the next proposal's
image, and split where the time goes, from the browser's resource timings:

- `to_post`: keydown -> the decision's POST goes out (the page's own work);
- `post`: the POST's round trip (the server stores the decision);
- `to_swap`: its answer -> the stream swaps the next proposal in (the worker proposes, the
  stream reads and sends it), split into `to_message` (its answer -> the stream's message
  arrives) and `swap` (the message -> the new panel is in the page: htmx's work);
- `to_image`: the swap -> the image's request goes out;
- `image`: the frame's round trip (drawing it);
- the total, `press_to_loaded`.

    .venv/bin/python benchmarks/key_to_frame.py --presses 60 [--repo /work/main]

`--repo` measures another checkout with the same script (its `tests.support.servers`, or
`app.devserver` before that existed: `--repo /tmp/old` for commit 99bf8bb, with this checkout's
.venv).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path

import httpx

PROBE = """() => {
  window.presses = [];
  const live = document.getElementById('live');
  let pending = null;
  let message = null;
  document.addEventListener('htmx:sse:before:message',
                            () => { message = performance.now(); }, true);
  document.addEventListener('keydown', (e) => {
    if (e.key !== 'a' || e.repeat) return;
    const panel = document.querySelector('.frame-panel');
    pending = {id: panel.dataset.proposalId, t0: performance.now()};
  }, true);
  new MutationObserver(() => {
    if (!pending) return;
    const panel = document.querySelector('.frame-panel');
    const img = document.getElementById('frame');
    if (!panel || panel.dataset.proposalId === pending.id || !img || pending.swap) return;
    const p = pending;
    p.swap = performance.now();
    p.message = message;
    p.origin = performance.timeOrigin;
    p.src = img.src;
    const done = () => {
      p.loaded = performance.now();
      window.presses.push(p);
      if (pending === p) pending = null;
    };
    if (img.complete && img.naturalWidth > 0) done();
    else img.addEventListener('load', done, {once: true});
  }).observe(live, {childList: true, subtree: true, attributes: true,
                    attributeFilter: ['src', 'data-proposal-id']});
}"""
TIMINGS = """(p) => {
  const entries = performance.getEntriesByType('resource');
  const post = entries.filter(e => e.name.includes('/decide') && e.startTime >= p.t0)[0];
  const image = entries.filter(e => e.name === p.src)[0];
  return {post: post && [post.startTime, post.responseEnd],
          image: image && [image.startTime, image.responseEnd]};
}"""


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return round(ordered[min(len(ordered) - 1, int(q * len(ordered)))], 1)


def summary(values: list[float]) -> dict[str, float]:
    return {"p50": round(statistics.median(values), 1), "p90": pct(values, 0.9)}


def measure(browser, live, presses: int) -> dict:  # noqa: ANN001
    from playwright.sync_api import expect

    run = {"env": "gridworld", "condition": "hybrid-blocker", "seed": 0, "oversight": "paper",
           "random_episodes": 200, "mpc_episodes": 0, "pg_episodes": 1}  # fmt: skip
    with httpx.Client(base_url=live.url, headers={"Authorization": f"Bearer {live.token}"}) as c:
        made = c.post("/api/runs", json=run)
        if made.status_code == 422:  # a checkout from before `oversight` (the paper's was all)
            made = c.post("/api/runs", json={k: v for k, v in run.items() if k != "oversight"})
        run_id = made.json()["id"]
    page = browser.new_page()
    page.goto(f"{live.url}/signin?next=/runs/{run_id}")
    page.fill("input[name=token]", live.token)
    page.click("button[type=submit]")
    expect(page.locator("#approve")).to_be_enabled(timeout=60000)
    page.evaluate(PROBE)
    names = ("to_post", "post", "to_swap", "to_message", "swap", "to_image", "image")
    parts: dict[str, list[float]] = {k: [] for k in names}
    totals = []
    raw: list[dict] = []
    for n in range(presses):
        expect(page.locator("#approve")).to_be_enabled(timeout=60000)
        page.keyboard.press("a")
        # Functions, not expressions: the page's CSP has no 'unsafe-eval'.
        page.wait_for_function("(n) => window.presses.length > n", arg=n, timeout=60000)
        p = page.evaluate("(n) => window.presses[n]", n)
        t = page.evaluate(TIMINGS, p)
        raw.append({**p, **t})
        totals.append(p["loaded"] - p["t0"])
        if t["post"] and t["image"]:
            parts["to_post"].append(t["post"][0] - p["t0"])
            parts["post"].append(t["post"][1] - t["post"][0])
            parts["to_swap"].append(p["swap"] - t["post"][1])
            if p.get("message") is not None and p["message"] >= t["post"][1]:
                parts["to_message"].append(p["message"] - t["post"][1])
                parts["swap"].append(p["swap"] - p["message"])
            parts["to_image"].append(t["image"][0] - p["swap"])
            parts["image"].append(t["image"][1] - t["image"][0])
    page.close()
    return {"press_to_loaded_ms": summary(totals), "presses": len(totals),
            **{f"{k}_ms": summary(v) for k, v in parts.items() if v}, "raw": raw}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presses", type=int, default=60)
    parser.add_argument("--repo", type=Path, default=Path(__file__).resolve().parents[1])
    parser.add_argument(
        "--raw", type=Path, help="also write each press's page timings (epoch: `origin`) here"
    )
    args = parser.parse_args()
    sys.path.insert(0, str(args.repo.resolve()))
    from playwright.sync_api import sync_playwright

    try:
        from tests.support.servers import LiveServer
    except ImportError:  # a checkout from before tests/support (99bf8bb, the regression's base)
        from app.devserver import LiveServer

    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        live = LiveServer(Path(tmp))
        live.start_server()
        live.start_worker()
        browser = p.chromium.launch(
            executable_path="/usr/bin/chromium",
            args=["--no-sandbox", "--disable-gpu", "--disable-background-networking"],
        )
        try:
            result = measure(browser, live, args.presses)
        finally:
            browser.close()
            live.stop()
    raw = result.pop("raw")
    if args.raw:
        args.raw.write_text(json.dumps(raw))
    load = [round(v, 2) for v in os.getloadavg()]
    print(json.dumps({"repo": str(args.repo), **result, "load_average": load}, indent=1))


if __name__ == "__main__":
    main()
