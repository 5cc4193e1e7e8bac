"""A long schemathesis run, every check, against a real server: the test suite's bounded run
(`tests/app/test_schema.py`) made larger and random.

Starts a real server (no worker) on a temporary SQLite file, with 3 runs that each have a
proposal waiting (so the schema's links reach real proposals), and runs the schemathesis CLI with
`tests/app/schemathesis.toml`, `--checks all`, N cases per operation and a seed. Prints the
schemathesis summary and a JSON line with the cases generated and the failures.

    PYTHONPATH=. .venv/bin/python benchmarks/schema_fuzz.py [--cases 500] [--seed 1]
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

# The test tooling (`tests.support`) is imported from the checkout, not an installed package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.core.db import upgrade_database, write_session  # noqa: E402
from app.models import ProposalRow, Run  # noqa: E402
from tests.support.servers import REPO, LiveServer  # noqa: E402

CONFIG = REPO / "tests" / "app" / "schemathesis.toml"
FUZZ_SETTINGS = {"OVERSEER_SIGNIN_LIMIT": "1000000"}
"""Its wrong-token probes, all from one address, would meet the limit (429 by design)."""


def seed_runs(url: str, n: int = 3) -> None:
    with write_session(url) as session:
        for i in range(n):
            run = Run(
                env="gridworld", condition="hybrid-blocker", seed=i, config={}, total_episodes=7,
                handover=1000, created_by="benchmark", status="waiting_for_human",
            )  # fmt: skip
            session.add(run)
            session.flush()
            session.add(
                ProposalRow(
                    run_id=run.id,
                    seq=0,
                    episode=1,
                    step=0,
                    phase="random",
                    state=1,
                    action=2,
                    reset_seed=0,
                    executed=[],
                )  # fmt: skip
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=500, help="cases per operation")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        server = LiveServer(Path(tmp), settings=FUZZ_SETTINGS)
        upgrade_database(server.db_url)
        seed_runs(server.db_url)
        server.start_server()
        try:
            result = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "schemathesis.cli",
                    "--config-file",
                    str(CONFIG),
                    "--no-color",
                    "run",
                    f"{server.url}/openapi.json",
                    "-H",
                    f"Authorization: Bearer {server.token}",
                    "--checks",
                    "all",
                    "--max-examples",
                    str(args.cases),
                    "--seed",
                    str(args.seed),
                    "--workers",
                    "1",
                    "--request-timeout",
                    "20",
                ],  # fmt: skip
                capture_output=True,
                text=True,
                cwd=tmp,  # schemathesis keeps a cache in its working folder
            )
        finally:
            server.stop()
    output = result.stdout + result.stderr
    # The failures (each with its reproduction), then the summary.
    start = next(
        (output.rfind(f"=== {part}") for part in ("FAILURES", "SUMMARY") if part in output), -1
    )
    tail = output[start - 40 :] if start >= 0 else output[-4000:]
    print(tail)
    generated = re.search(r"(\d+) generated", output)
    failures = re.search(r"(\d+) failures?", output.splitlines()[-1] if output else "")
    print(
        json.dumps(
            {
                "exit_code": result.returncode,
                "generated": int(generated.group(1)) if generated else None,
                "failures": int(failures.group(1)) if failures else 0,
                "cases_per_operation": args.cases,
                "seed": args.seed,
            }
        )
    )


if __name__ == "__main__":
    main()
