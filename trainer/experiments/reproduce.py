"""The reproduction (`overseer reproduce`): the paper's four conditions over seeds, and report.

`--env all` (the default) is the paper's two worlds; `--env` also takes any env `overseer run`
does, several times or as a comma list, with `--env-kwargs`, `--catastrophe` and `--max-steps`
applying to each. Runs go to `DIR/<env>/<condition>/seed<N>/` (the files `trainer.results.save_run`
writes; `<env>` made folder-safe by `trainer.experiments.runs.env_dir_name`), in
parallel worker processes with one torch thread each. A run whose `summary.json` exists is not run
again, so an interrupted reproduction resumes where it stopped; a finished run made with other
settings is refused rather than mixed in. The report (`DIR/REPORT.md`, `DIR/figures/*.png`) is
rebuilt from every finished run at the end.
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trainer.errors import OverseerError
from trainer.experiments.pool import run_in_pool
from trainer.experiments.report import write_report
from trainer.experiments.runs import find_envs, paper_envs, run_dir
from trainer.results import save_run
from trainer.schedule import EpisodeRecord, RunHooks, run
from trainer.settings import CONDITIONS, RunConfig

PROGRESS_EVERY = 10
"""Workers report progress in batches of this many episodes, to keep the queue quiet."""


@dataclass
class ReproduceConfig:
    """Settings of one `overseer reproduce` invocation."""

    out: Path
    """The reproduction directory; runs, report and figures go under it."""
    envs: tuple[str, ...] = field(default_factory=paper_envs)
    """Which envs to reproduce: built-in names or Gymnasium ids; the env settings
    (`env_kwargs`, `catastrophe`, `max_steps`) go in `overrides` and apply to each."""
    seeds: int = 5
    """Seeds 0 .. seeds-1 of every condition."""
    conditions: tuple[str, ...] = CONDITIONS
    """Which of the paper's conditions to run."""
    workers: int = 0
    """Worker processes; 0 takes every core."""
    overrides: dict[str, Any] = field(default_factory=dict)
    """RunConfig fields set for every run (short budgets for smoke tests); empty is the paper's."""


# ---------------------------------------------------------------------------------------------
# The runs
# ---------------------------------------------------------------------------------------------


def plan_runs(config: ReproduceConfig) -> list[RunConfig]:
    """Every RunConfig of the reproduction, the slowest first so the pool ends evenly.

    Island's hybrid runs (a CNN dynamics model driving MPC) take longest, GridWorld's PG shortest.
    """
    planned = [
        RunConfig(env=env, condition=condition, seed=seed, **config.overrides)
        for env in config.envs
        for condition in config.conditions
        for seed in range(config.seeds)
    ]
    for run_config in planned:
        run_config.validate()
    # Longest first, so the pool's last minutes are not one long run: image worlds (the CNNs),
    # then the hybrid conditions (their model fits).
    return sorted(
        planned,
        key=lambda c: (not c.spec().codec.image, not c.hybrid, c.env, c.condition, c.seed),
    )


def finished(out: Path, run_config: RunConfig) -> bool:
    """Whether this run is already in `out`; a finished run with other settings is an error."""
    folder = run_dir(out, run_config.env, run_config.condition, run_config.seed)
    if not (folder / "summary.json").exists():
        return False
    stored = json.loads((folder / "config.json").read_text())
    wanted = run_config.to_dict()
    differing = sorted(k for k in set(stored) | set(wanted) if stored.get(k) != wanted.get(k))
    if differing:
        raise OverseerError(
            f"{folder} holds a finished run made with other settings (differs in: "
            f"{', '.join(differing)}); use another --out, or delete that folder to rerun it"
        )
    return True


def train_one(config_dict: dict[str, Any], out: str, report: Callable[[int], None]) -> float:
    """Worker body: one run, saved under `out`; returns its wall seconds."""

    class Progress(RunHooks):
        def __init__(self) -> None:
            self.pending = 0

        def on_episode(self, record: EpisodeRecord) -> None:
            self.pending += 1
            if self.pending >= PROGRESS_EVERY:
                report(self.pending)
                self.pending = 0

    config = RunConfig.from_dict(config_dict)
    hooks = Progress()
    result = run(config, hooks=hooks)
    # Units not reported (a short run) are still owed to the bar.
    report(config.total_episodes() - len(result.records) + hooks.pending)
    save_run(run_dir(Path(out), config.env, config.condition, config.seed), result)
    return float(result.summary["wall_seconds"])


def reproduce(config: ReproduceConfig, progress: bool = True, command: str = "") -> dict[str, Any]:
    """Runs what is missing of the reproduction, then writes the report; returns the timing.

    `command`, the command line that asked for it, is kept with the timing in `DIR/timing.json`.

    Raises:
        OverseerError: when a run failed (after the others finished and the report was written),
            or when `out` holds finished runs made with other settings.
    """
    out = Path(config.out)
    planned = plan_runs(config)
    todo = [c for c in planned if not finished(out, c)]
    workers = config.workers or os.cpu_count() or 1
    # Read before the runs: the checkout may move on while they go.
    commit = git_commit()
    started, load_before = time.perf_counter(), os.getloadavg()
    jobs = [(c.to_dict(), str(out)) for c in todo]
    results = run_in_pool(
        train_one,
        jobs,
        total=sum(c.total_episodes() for c in todo),
        unit="ep",
        desc=f"reproduce {len(todo)}/{len(planned)} runs",
        workers=min(workers, max(len(todo), 1)),
        progress=progress,
    )
    failures = [(c, r) for c, r in zip(todo, results, strict=True) if isinstance(r, Exception)]
    timing = {
        "command": command,
        "planned_runs": len(planned),
        "ran": len(todo) - len(failures),
        "skipped_finished": len(planned) - len(todo),
        "failed": len(failures),
        "git_commit": commit,
        "workers": workers,
        "cpu_count": os.cpu_count(),
        "wall_seconds": round(time.perf_counter() - started, 1),
        "loadavg_before": [round(v, 2) for v in load_before],
        "loadavg_after": [round(v, 2) for v in os.getloadavg()],
    }
    append_timing(out, timing)
    # Every env in the directory, not just this call's: a reproduction may be made env by env.
    write_report(out, [*config.envs, *(e for e in find_envs(out) if e not in config.envs)])
    if failures:
        lines = [f"{c.env}/{c.condition}/seed{c.seed}: {r!r}" for c, r in failures]
        raise OverseerError(f"{len(failures)} run(s) failed:\n" + "\n".join(lines))
    return timing


def git_commit() -> str | None:
    """The code's commit (+ "-dirty"): resuming only checks settings, so record what ran."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "trainer"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return commit + ("-dirty" if dirty else "")


def append_timing(out: Path, timing: dict[str, Any]) -> None:
    """Keeps every invocation's timing in `DIR/timing.json`: a resumed reproduction has several."""
    path = out / "timing.json"
    out.mkdir(parents=True, exist_ok=True)
    history = json.loads(path.read_text()) if path.exists() else []
    path.write_text(json.dumps([*history, timing], indent=2) + "\n")
