"""Frames per second a run page receives while the blocker is in control.

Starts a real server and worker on a temporary SQLite file, runs a gridworld hybrid-blocker run
whose handover comes early (the scripted human gives the labels), then reads the page's live
stream as a browser does for `--seconds`: every SSE message, and every new frame image it names
(fetched, as the <img> would be). Prints messages/s, new frames/s and bytes/s. The stream polls the
database every `--interval` seconds (OVERSEER_STREAM_INTERVAL_S), capping the rate at 1/interval.

    PYTHONPATH=. .venv/bin/python benchmarks/frames.py [--seconds 10] [--interval 0.03]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
import time
from pathlib import Path

import httpx

# The test tooling (`tests.support`) is imported from the checkout, not an installed package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.core.db import upgrade_database  # noqa: E402
from app.worker.replay import replay  # noqa: E402
from tests.support.servers import LiveServer  # noqa: E402

FRAME_SRC = re.compile(r'id="frame" src="([^"]+)"')


def measure(server: LiveServer, run_id: int, seconds: float) -> dict[str, float]:
    with httpx.Client(base_url=server.url, timeout=30) as browser:
        browser.get(f"/signin?token={server.token}&name=bench")  # the session cookie
        messages = frames = 0
        stream_bytes = image_bytes = 0
        last_src = None
        started = time.perf_counter()
        with browser.stream("GET", f"/runs/{run_id}/stream") as stream:
            for line in stream.iter_lines():
                stream_bytes += len(line) + 1
                if line == "":
                    messages += 1
                match = FRAME_SRC.search(line)
                if match and match.group(1) != last_src:
                    last_src = match.group(1)
                    image = browser.get(last_src.replace("&amp;", "&"))
                    image.raise_for_status()
                    image_bytes += len(image.content)
                    frames += 1
                if time.perf_counter() - started >= seconds:
                    break
        elapsed = time.perf_counter() - started
    return {
        "seconds": round(elapsed, 2),
        "messages_per_s": round(messages / elapsed, 1),
        "new_frames_per_s": round(frames / elapsed, 1),
        "stream_kib_per_s": round(stream_bytes / elapsed / 1024, 1),
        "image_kib_per_s": round(image_bytes / elapsed / 1024, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--interval", type=float, default=0.03, help="stream poll interval (s)")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        server = LiveServer(Path(tmp), stream_interval_s=args.interval)
        upgrade_database(server.db_url)
        server.start_server()
        server.start_worker()
        try:
            with server.client() as http:
                run_id = http.post(
                    "/api/runs",
                    json={"env": "gridworld", "condition": "hybrid-blocker", "seed": 0,
                          "handover": 50, "random_episodes": 5, "mpc_episodes": 0,
                          "pg_episodes": 5000},
                ).json()["id"]  # fmt: skip
                replay(server.url, server.token, run_id)
                deadline = time.monotonic() + 60
                while not http.get(f"/api/runs/{run_id}").json()["blocker_active"]:
                    if time.monotonic() > deadline:
                        raise RuntimeError("the blocker never took over")
                    time.sleep(0.1)
                before = http.get(f"/api/runs/{run_id}").json()["blocker_decisions"]
                result = measure(server, run_id, args.seconds)
                after = http.get(f"/api/runs/{run_id}").json()["blocker_decisions"]
                result["blocker_decisions_per_s"] = round((after - before) / result["seconds"], 1)
                result["stream_interval_s"] = args.interval
        finally:
            server.stop()
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
