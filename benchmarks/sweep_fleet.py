"""A sweep on the worker fleet: `overseer reproduce --database` with 3 workers, one killed -9.

A 12-run sweep (GridWorld, the four conditions x 3 seeds) is enqueued by the real command (a
process of its own) in a fresh database; 3 worker processes run it; once a quarter of its episodes
are done, the worker holding a run is killed with -9 (its run is taken over once its lease runs
out). Then the local pool runs the same reproduction. Reported: both wall times, the takeovers,
and whether the REPORT.md (its tables up to the wall-time one), its figures and the numbers they
are built from are the same.

    PYTHONPATH=. nice -n 15 .venv/bin/python benchmarks/sweep_fleet.py [--engine sqlite]
        [--phases full]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# The test tooling (`tests.support`) is imported from the checkout, not an installed package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sqlalchemy import func, select  # noqa: E402

from app.core.db import read_session, upgrade_database  # noqa: E402
from app.models import ACTIVE_STATUSES, LeaseRow, Run  # noqa: E402
from app.services.sweeps import stored_run_data  # noqa: E402
from tests.support.postgres import PostgresServer  # noqa: E402
from tests.support.servers import REPO, LiveServer  # noqa: E402
from tests.support.study import report_numbers, report_without_wall_time  # noqa: E402
from trainer.experiments.reproduce import ReproduceConfig, reproduce  # noqa: E402
from trainer.experiments.runs import load_env_runs  # noqa: E402
from trainer.settings import CONDITIONS, RunConfig  # noqa: E402

PHASES = {
    "small": {"random_episodes": 20, "mpc_episodes": 40, "pg_episodes": 240, "handover": 200},
    "full": {},
}
"""`small`: a quarter of the paper's episodes (300 a run) and a fifth of its labels."""
SEEDS = 3
KILL_AT = 0.25
"""The share of the sweep's episodes done when a worker holding a run is killed."""


def kill_a_holder(url: str, total_episodes: int, server: LiveServer) -> dict:
    """Waits until `KILL_AT` of the episodes are done, then kills -9 the worker of a run it is in
    the middle of; returns which."""
    while True:
        if any(worker.poll() is not None for worker in server.workers):
            log = (server.tmp / "worker.log").read_text()
            raise SystemExit(f"a worker exited before the kill:\n{log[-3000:]}")
        with read_session(url) as session:
            done = session.scalar(select(func.sum(Run.episode))) or 0
            held = session.execute(
                select(Run.id, Run.worker_id, Run.episode, Run.total_episodes).where(
                    Run.status.in_(ACTIVE_STATUSES), Run.episode > 0
                )
            ).first()
        if done >= KILL_AT * total_episodes and held is not None:
            run_id, worker_id, episode, total = held
            pid = int(worker_id.split(":")[1])  # host:pid:random (`new_worker_id`)
            os.kill(pid, signal.SIGKILL)
            return {"run": run_id, "pid": pid, "at_episode": f"{episode}/{total}",
                    "sweep_episodes_done": f"{done}/{total_episodes}"}  # fmt: skip
        time.sleep(0.2)


def fleet(tmp: Path, url: str, flags: list[str], total_episodes: int, workers: int) -> dict:
    """The sweep on `workers` workers, one killed; its timing and what was killed."""
    upgrade_database(url)
    server = LiveServer(tmp, database_url=url, settings={"OVERSEER_IDLE_POLL_S": "0.2"})
    try:
        server.start_workers(workers)
        started = time.perf_counter()
        command = subprocess.Popen(
            [sys.executable, "-m", "app.cli", *flags, f"--out={tmp / 'fleet'}",
             f"--database={url}", "--quiet"],
            env=server.env(), cwd=REPO,
        )  # fmt: skip
        killed = kill_a_holder(url, total_episodes, server)
        if command.wait() != 0:
            raise SystemExit(f"the sweep command exited {command.returncode}")
        seconds = time.perf_counter() - started
        with read_session(url) as session:
            takeovers = session.scalar(
                select(func.count()).select_from(LeaseRow).where(LeaseRow.outcome == "expired")
            )
            run_ids = list(session.scalars(select(Run.id).order_by(Run.id)))
        return {"seconds": round(seconds, 1), "killed": killed, "takeovers": takeovers,
                "runs": stored_run_data(url, run_ids)}  # fmt: skip
    finally:
        server.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--engine", choices=("postgresql", "sqlite"), default="postgresql")
    parser.add_argument("--phases", choices=tuple(PHASES), default="small")
    parser.add_argument("--workers", type=int, default=3)
    args = parser.parse_args()
    overrides = PHASES[args.phases]
    flags = ["reproduce", "--env=gridworld", f"--seeds={SEEDS}",
             *(f"--set={k}={v}" for k, v in overrides.items())]  # fmt: skip
    config = ReproduceConfig(Path("unused"), ("gridworld",), SEEDS, CONDITIONS, overrides=overrides)
    total = len(CONDITIONS) * SEEDS * RunConfig(**overrides).total_episodes()
    postgres = PostgresServer().start() if args.engine == "postgresql" else None
    try:
        with tempfile.TemporaryDirectory() as name:
            tmp = Path(name)
            url = postgres.new_database() if postgres else f"sqlite:///{tmp / 'fleet.sqlite'}"
            on_fleet = fleet(tmp, url, flags, total, args.workers)
            config.out, config.workers = tmp / "local", 2
            started = time.perf_counter()
            reproduce(config, progress=False)
            local_seconds = time.perf_counter() - started
            local = [r for group in load_env_runs(config.out, "gridworld").values() for r in group]
            figures = sorted(p.name for p in (tmp / "local" / "figures").iterdir())
            same_figures = all(
                (tmp / "fleet" / "figures" / f).read_bytes()
                == (tmp / "local" / "figures" / f).read_bytes()
                for f in figures
            )
            tables = report_without_wall_time(tmp / "fleet")
            result = {
                "engine": args.engine, "phases": args.phases, "runs": len(on_fleet["runs"]),
                "workers": args.workers, "fleet_seconds": on_fleet["seconds"],
                "local_pool_seconds (2 processes)": round(local_seconds, 1),
                "killed": on_fleet["killed"], "takeovers": on_fleet["takeovers"],
                "same_numbers": report_numbers(on_fleet["runs"]) == report_numbers(local),
                "same_report_tables": tables == report_without_wall_time(tmp / "local"),
                "same_figures": same_figures, "figures": figures,
                "report": tables,
            }  # fmt: skip
    finally:
        if postgres is not None:
            postgres.stop()
    report = result.pop("report")
    print(json.dumps(result, indent=2))
    print(report)


if __name__ == "__main__":
    main()
