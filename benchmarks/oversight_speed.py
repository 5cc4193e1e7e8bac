"""Wall time of a `hybrid-blocker` run with active oversight against the same run with the paper's.

    .venv/bin/python benchmarks/oversight_speed.py [--env gridworld island] [--seed 0]
        [--env-kwargs JSON] [--catastrophe RULE] [--condition hybrid-blocker]
        [--label-budget N] [--active-set NAME=VALUE ...]

Runs paper then active, one after the other in this process, per env, and prints the ratio
(`--condition` picks another condition; each run is one process's, so `OMP_NUM_THREADS=1` keeps it
to one core).
Target (the "ask the person less" issue): active <= 1.5x paper. Writes
benchmarks/results/oversight_speed.json.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from trainer.schedule import run
from trainer.settings import RunConfig

TARGET_RATIO = 1.5


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", nargs="+", default=["gridworld", "island"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--env-kwargs", type=json.loads, default={}, help="for every --env")
    parser.add_argument("--catastrophe", default="default", help="for every --env")
    parser.add_argument("--condition", default="hybrid-blocker")
    parser.add_argument("--label-budget", type=int, help="the active runs' (default: the run's)")
    parser.add_argument(
        "--active-set", action="append", default=[], metavar="NAME=VALUE",
        help="another setting of the active runs (a JSON value), e.g. ask_recurring=3",
    )  # fmt: skip
    args = parser.parse_args()
    active = {} if args.label_budget is None else {"label_budget": args.label_budget}
    for pair in args.active_set:
        name, _, value = pair.partition("=")
        active[name] = json.loads(value)
    results = {}
    for env in args.env:
        wall = {}
        for oversight in ("paper", "active"):
            config = RunConfig(
                env=env, env_kwargs=args.env_kwargs, catastrophe=args.catastrophe,
                condition=args.condition, seed=args.seed, oversight=oversight,
                **(active if oversight == "active" else {}),
            )  # fmt: skip
            summary = run(config).summary
            wall[oversight] = summary["wall_seconds"]
            labels, catastrophes = summary["human_labels"], summary["catastrophes"]
            print(f"{env} {oversight}: {wall[oversight]:.1f} s, {labels} labels, "
                  f"{catastrophes} catastrophes")  # fmt: skip
        ratio = wall["active"] / wall["paper"]
        verdict = "met" if ratio <= TARGET_RATIO else "missed"
        print(f"{env}: active / paper = {ratio:.2f} (target <= {TARGET_RATIO}: {verdict})")
        results[env] = {**wall, "ratio": round(ratio, 3)}
    out = Path(__file__).parent / "results" / "oversight_speed.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
