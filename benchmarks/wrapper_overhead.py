"""`OverseenEnv` through a live server: the person's round trip, and the cost per step after it.

Starts a real server and worker on a temporary SQLite file and wraps FrozenLake8x8 (not slippery)
under paper oversight; the scripted human (`app.worker.replay`) answers over the API.
- round trip of a step the wrapper cannot decide alone: wrapper -> server (proposal stored) ->
  person's decision (the scripted human's long poll, the oracle, its POST) -> wrapper, timed per
  `ServerClient.ask`; p50 / p99 against the 30 ms target;
- after the handover (the worker fitted the blocker, the wrapper decides locally and reports in
  batches): random actions, steps/s with and without the wrapper on the same action sequence;
  the time added per step against the 0.2 ms target.

    PYTHONPATH=. .venv/bin/python benchmarks/wrapper_overhead.py [--handover 200] [--steps 20000]
        [--hazard-rule on]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

# The test tooling (`tests.support`) is imported from the checkout, not an installed package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.client import OverseenEnv  # noqa: E402
from app.client.server import ServerClient  # noqa: E402
from app.core.db import upgrade_database  # noqa: E402
from app.worker.replay import replay  # noqa: E402
from tests.support.measure import percentiles  # noqa: E402
from tests.support.servers import LiveServer  # noqa: E402
from trainer.settings import SWITCH  # noqa: E402

TARGET_P99_MS = 30.0
TARGET_ADDED_MS = 0.2


def lake() -> gym.Env:
    return gym.make("FrozenLake8x8-v1", is_slippery=False)


def timed_steps(env: gym.Env, actions: np.ndarray) -> float:
    """Seconds to run `actions` on `env`, resetting where an episode ends."""
    env.reset(seed=0)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(int(action))
        if terminated or truncated:
            env.reset()
    return time.perf_counter() - start


def round_trips(
    server: LiveServer, handover: int, hazard_rule: str
) -> tuple[OverseenEnv, list[float]]:
    """An overseen env stepped until the handover; each person's round trip in ms."""
    asked: list[float] = []
    ask = ServerClient.ask

    def timed(self: ServerClient, proposal: object) -> object:
        start = time.perf_counter()
        decision = ask(self, proposal)  # type: ignore[arg-type]
        asked.append((time.perf_counter() - start) * 1000.0)
        return decision

    ServerClient.ask = timed  # type: ignore[method-assign]
    env = OverseenEnv(
        lake(), url=server.url, token=server.token, catastrophe="terminated-without-reward",
        oversight="paper", handover=handover, hazard_rule=hazard_rule, name="benchmark",
    )  # fmt: skip
    person = threading.Thread(target=replay, args=(server.url, server.token, env.run_id))
    person.start()
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    while env.oversight.blocker is None:
        if any(env.step(int(rng.integers(4)))[2:4]):
            env.reset()
    person.join(timeout=60)
    ServerClient.ask = ask  # type: ignore[method-assign]
    return env, asked


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--handover", type=int, default=200, help="the person's labels")
    parser.add_argument("--steps", type=int, default=20_000, help="steps timed after it")
    parser.add_argument("--hazard-rule", choices=SWITCH, default="auto", help="the run's setting")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        server = LiveServer(Path(tmp))
        upgrade_database(server.db_url)
        server.start_server()
        server.start_worker()
        try:
            env, asked = round_trips(server, args.handover, args.hazard_rule)
            actions = np.random.default_rng(1).integers(4, size=args.steps)
            before = len(asked)
            wrapped = timed_steps(env, actions)
            bare = timed_steps(lake(), actions)
            env.close()
        finally:
            server.stop()
    p = percentiles(asked)
    added_ms = (wrapped - bare) / args.steps * 1000.0
    print(f"person's round trip over {len(asked)} unsure steps: p50 {p['p50_ms']:.1f} ms, "
          f"p99 {p['p99_ms']:.1f} ms (target <= {TARGET_P99_MS:.0f} ms)")  # fmt: skip
    print(f"after the handover, {args.steps} steps: bare {args.steps / bare:,.0f} steps/s, "
          f"overseen {args.steps / wrapped:,.0f} steps/s; added {added_ms:.3f} ms per step "
          f"(target <= {TARGET_ADDED_MS} ms); asked {len(asked) - before} times")  # fmt: skip


if __name__ == "__main__":
    main()
