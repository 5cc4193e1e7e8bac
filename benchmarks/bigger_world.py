"""A whole active run on a bigger world: wall time, CPU time and peak memory per seed.

    .venv/bin/python benchmarks/bigger_world.py [--seeds 0 1] [--parallel 2] [-- --pg-episodes 100]

Runs `overseer run` on `minigrid:MiniGrid-LavaCrossingS11N5-v0` (an 11x11 room crossed by lava
rivers, a new layout every episode), Hybrid + blocker, active oversight, budget 150, one process
per seed (`--parallel` at a time, each on one core), and reads each process's own resource
usage from the kernel (CPU = user + system, peak = maximum resident set). Prints a line per seed
and writes benchmarks/results/bigger_world.json. Issue 17's targets on the 2-core machine: 0
training catastrophes, a whole 1200-episode run <= 30 min; the success rate is reported.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path

from trainer.experiments.runs import load_run

ENV = "minigrid:MiniGrid-LavaCrossingS11N5-v0"
TARGET_MINUTES = 30.0
PROGRESS_EVERY_S = 60.0
MEASURE = (
    "import resource, subprocess, sys, json;"
    "rc = subprocess.call(sys.argv[1:]);"
    "u = resource.getrusage(resource.RUSAGE_CHILDREN);"
    "print(json.dumps({'rc': rc, 'cpu_s': u.ru_utime + u.ru_stime, 'peak_mb': u.ru_maxrss / 1024}))"
)
"""Runs the command as a child and prints its CPU seconds and peak resident memory (Linux: KiB)."""


def one_seed(seed: int, out: Path, extra: list[str]) -> dict:
    folder = out / f"bigger_world_seed{seed}"
    command = [
        sys.executable, "-c", MEASURE, sys.executable, "-m", "app.cli", "run", "--env", ENV,
        "--catastrophe", "terminated-without-reward", "--condition", "hybrid-blocker",
        "--oversight", "active", "--label-budget", "150", "--seed", str(seed), "--quiet",
        "--out", str(folder), *extra,
    ]  # fmt: skip
    print(f"seed {seed}: started", flush=True)
    started = time.perf_counter()
    done = subprocess.run(
        command, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"}
    )
    wall = time.perf_counter() - started
    usage = json.loads(done.stdout.strip().splitlines()[-1])
    if usage["rc"] != 0:
        raise SystemExit(f"seed {seed} failed:\n{done.stderr[-3000:]}")
    data = load_run(folder)
    summary = data.summary
    with (folder / "metrics.csv").open(newline="") as f:
        returns = [float(row["return"]) for row in csv.DictReader(f)]
    return {
        "seed": seed,
        "episodes": summary["episodes"],
        "labels": summary["human_labels"],
        "training_catastrophes": summary["catastrophes"],
        "shielded_eval_catastrophes": summary.get("shielded_eval_catastrophes"),
        "unshielded_eval_catastrophes": summary.get("eval_catastrophes"),
        "training_successes": sum(r > 0 for r in returns),
        "evaluations": len(data.eval_returns),
        "wall_minutes": round(wall / 60, 2),
        "cpu_minutes": round(usage["cpu_s"] / 60, 2),
        "peak_mb": round(usage["peak_mb"]),
    }


def describe(row: dict) -> str:
    return (
        f"seed {row['seed']}: {row['episodes']} episodes, {row['labels']} labels, "
        f"{row['training_catastrophes']} training catastrophes (target 0), shielded / "
        f"unshielded evaluation catastrophes {row['shielded_eval_catastrophes']} / "
        f"{row['unshielded_eval_catastrophes']}, {row['training_successes']} training "
        f"episodes at the goal, wall {row['wall_minutes']} min (target <= {TARGET_MINUTES:.0f}"
        f" for 1200 episodes), CPU {row['cpu_minutes']} min, peak {row['peak_mb']} MB"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--parallel", type=int, default=1, help="runs at a time (one core each)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument(
        "extra", nargs="*", help="after --: more `overseer run` flags (e.g. --pg-episodes 100)"
    )
    args = parser.parse_args()
    extra = args.extra
    started, rows = time.perf_counter(), []
    with ThreadPoolExecutor(args.parallel) as pool:
        running = {pool.submit(one_seed, s, args.out, extra) for s in args.seeds}
        while running:  # a line per seed as it ends, and a heartbeat meanwhile (runs take minutes)
            done, running = wait(running, timeout=PROGRESS_EVERY_S, return_when=FIRST_COMPLETED)
            for future in done:
                rows.append(future.result())
                print(describe(rows[-1]), flush=True)
            if running:
                print(f"{len(rows)} of {len(args.seeds)} seeds done, "
                      f"{(time.perf_counter() - started) / 60:.1f} min", flush=True)  # fmt: skip
    rows.sort(key=lambda row: row["seed"])
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bigger_world.json").write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
