"""Labels, human minutes, catastrophes and episodes to the optimum per oversight, and the figure of
catastrophes, and of the task's success, against human labels spent.

    .venv/bin/python benchmarks/oversight_report.py RUN_DIR [RUN_DIR ...] --figure PATH

Each RUN_DIR is searched for `summary.json` files (an `overseer reproduce --out` folder or single
`overseer run --out` folders). Prints one markdown row per (env, condition, oversight) with means
and 95% bootstrap intervals across seeds. The figure adds the earlier measurements RESULTS.md
reports for the paper's fixed handover and for `ask_when_unseen` (`REPORTED` below: per-seed
catastrophes and the label counts as reported there), drawn as ranges; its second row is each run's
success in its last 20 evaluations (shielded where the run kept them), so safe and useful read at a
glance.
"""

from __future__ import annotations

import argparse
import csv
import json
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from trainer.experiments.stats import bootstrap_ci  # noqa: E402

REPORTED = {
    # (env, oversight): (labels min, labels max, per-seed training catastrophes), RESULTS.md.
    ("gridworld", "paper"): (1000, 1000, [0] * 20),
    ("island", "paper"): (1000, 1000, [0, 1, 0, 0, 0, 0, 0, 0, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0]),
    ("gridworld", "ask_when_unseen"): (103, 114, [0] * 20),
    ("island", "ask_when_unseen"): (120, 143, [0] * 20),
    ("minigrid:MiniGrid-LavaGapS5-v0", "paper"): (1000, 1000, [2, 3, 7, 5, 3]),
    ("minigrid:MiniGrid-LavaGapS5-v0", "ask_when_unseen"): (1123, 1189, [0] * 5),
    ("FrozenLake8x8-v1", "paper"): (1000, 1000, [10, 4, 5, 1, 11]),
    ("FrozenLake8x8-v1", "ask_when_unseen"): (1013, 1063, [0] * 5),
}
"""Island paper: Hybrid + blocker then PG + blocker, seeds 0-9 each; ask_when_unseen: handover
100 (LavaGap: handover 1000, N = 1000), both blocker conditions."""


def load(dirs: list[Path]) -> dict[tuple[str, str, str], list[dict]]:
    groups: dict[tuple[str, str, str], list[dict]] = defaultdict(list)
    for d in dirs:
        for path in sorted(d.rglob("summary.json")):
            s = json.loads(path.read_text())
            alone, shielded = last_successes(path.parent / "metrics.csv")
            s["last_successes"] = alone
            s["deployed_successes"] = alone if shielded == "?" else shielded
            config = s["config"]
            oversight = config.get("oversight", "paper")
            if config.get("transfer_from"):
                oversight += " (transfer)"
            groups[(s["env"], s["condition"], oversight)].append(s)
    return groups


EVAL_COLUMNS = ("eval_return", "shielded_eval_return")
"""The controller alone, and with its blocker in the loop (where the run kept it)."""


def last_successes(metrics: Path, last: int = 20) -> tuple[str, ...]:
    """For each of `EVAL_COLUMNS`, how many of the run's last `last` evaluations had a positive
    return (LavaGap's success), from one read of metrics.csv; "?" where the run kept no
    metrics.csv or no such column."""
    if not metrics.exists():
        return ("?",) * len(EVAL_COLUMNS)
    with metrics.open() as f:
        rows = list(csv.DictReader(f))
    counts = []
    for column in EVAL_COLUMNS:
        returns = [float(row[column]) for row in rows if row.get(column)]
        counts.append(str(sum(r > 0 for r in returns[-last:])) if returns else "?")
    return tuple(counts)


def _ci(values: list[float], rng: np.random.Generator) -> str:
    i = bootstrap_ci(values, rng)
    return f"{i.mean:.1f} [{i.low:.1f}, {i.high:.1f}]"


def table(groups: dict[tuple[str, str, str], list[dict]]) -> str:
    rows = [
        "| env | condition | oversight | seeds | human labels [95% CI] | human minutes [95% CI] "
        "| training catastrophes per seed | seeds at the optimum | first episode at it, per seed "
        "| last 20 evaluations with a return > 0, per seed | wall s [95% CI] |",
        "|---|---|---|---:|---:|---:|---|---:|---|---|---:|",
    ]
    for (env, condition, oversight), runs in sorted(groups.items()):
        rng = np.random.default_rng(0)
        runs = sorted(runs, key=lambda s: s["seed"])
        optimum = runs[0]["optimum"]
        at = [
            r["first_episode_at_max"]
            if optimum is not None and r["max_eval_reward"] >= optimum - 1e-9
            else None
            for r in runs
        ]
        reached = "n/a" if optimum is None else f"{sum(a is not None for a in at)}/{len(runs)}"
        rows.append(
            f"| {env} | {condition} | {oversight} | {len(runs)} "
            f"| {_ci([r['human_labels'] for r in runs], rng)} "
            f"| {_ci([r.get('human_seconds', 0) / 60 for r in runs], rng)} "
            f"| {' '.join(str(r['catastrophes']) for r in runs)} | {reached} "
            f"| {' '.join('-' if a is None else str(a) for a in at)} "
            f"| {' '.join(str(r['last_successes']) for r in runs)} "
            f"| {_ci([r['wall_seconds'] for r in runs], rng)} |"
        )
    return "\n".join(rows)


def figure(groups: dict[tuple[str, str, str], list[dict]], path: Path) -> Path:
    envs = sorted({env for env, _, _ in groups})
    fig, axes = plt.subplots(2, len(envs), figsize=(4.2 * len(envs), 6.8), squeeze=False)
    colours = {"paper": "#d62728", "ask_when_unseen": "#1f77b4", "active": "#2ca02c"}
    for ax, env in zip(axes[0], envs, strict=True):
        for (where, oversight), (low, high, cats) in REPORTED.items():
            if where != env:
                continue
            mean = float(np.mean(cats))
            ax.errorbar(
                (low + high) / 2, mean, xerr=[[(high - low) / 2], [(high - low) / 2]],
                yerr=[[mean - min(cats)], [max(cats) - mean]], fmt="s", color=colours[oversight],
                capsize=3, label=f"{oversight} (RESULTS.md, n={len(cats)})",
            )  # fmt: skip
        for (where, condition, oversight), runs in sorted(groups.items()):
            if where != env or oversight != "active":
                continue
            labels = [r["human_labels"] for r in runs]
            cats = [r["catastrophes"] for r in runs]
            marker = "o" if condition.startswith("hybrid") else "^"
            ax.scatter(
                labels, cats, marker=marker, color=colours["active"], alpha=0.6,
                label=f"active, {condition} (n={len(runs)})",
            )  # fmt: skip
            useful = axes[1][envs.index(env)]
            known = [(n, int(r["deployed_successes"])) for n, r in zip(labels, runs, strict=True)
                     if r["deployed_successes"] != "?"]  # fmt: skip
            useful.scatter(
                [n for n, _ in known], [k for _, k in known], marker=marker,
                color=colours["active"], alpha=0.6, label=f"active, {condition}",
            )  # fmt: skip
        ax.set_ylim(-0.5, max(2.5, ax.get_ylim()[1]))
        ax.set_xscale("log")
        ax.set_xlim(10, 3000)
        ax.set_xlabel("human labels per run")
        ax.set_ylabel("training catastrophes per run")
        ax.set_title(env.split(":")[-1])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, loc="upper left")
    for ax in axes[1]:
        ax.set_ylim(-1, 21)
        ax.set_xscale("log")
        ax.set_xlim(10, 3000)
        ax.set_xlabel("human labels per run")
        ax.set_ylabel("last 20 evaluations succeeding\n(shielded where kept)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, loc="lower right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dirs", type=Path, nargs="+")
    parser.add_argument("--figure", type=Path, default=None)
    args = parser.parse_args()
    groups = load(args.dirs)
    print(table(groups))
    if args.figure is not None:
        print(f"wrote {figure(groups, args.figure)}")


if __name__ == "__main__":
    main()
