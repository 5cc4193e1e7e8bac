"""`overseer reproduce`: the paper's four conditions on both envs over seeds, figures, tables.

`--env all` (the default) is the paper's two worlds; `--env` also takes any env `overseer run`
does, several times or as a comma list, with `--env-kwargs`, `--catastrophe` and `--max-steps`
applying to each. Runs go to `DIR/<env>/<condition>/seed<N>/` (the files `trainer.results.save_run`
writes; `<env>` made folder-safe by `trainer.aggregate.env_dir_name`), in
parallel worker processes with one torch thread each. A run whose `summary.json` exists is not run
again, so an interrupted reproduction resumes where it stopped; a finished run made with other
settings is refused rather than mixed in. The report (`DIR/REPORT.md`, `DIR/figures/*.png`) is
rebuilt from every finished run at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from trainer.aggregate import (
    catastrophe_table,
    env_dir_name,
    env_label,
    find_envs,
    load_env_runs,
    oversight_table,
    paper_envs,
    reward_table,
    run_dir,
)
from trainer.errors import OverseerError

ALL_ENVS = "all"
"""`--env all`: the paper's two worlds."""
BUDGET_FLAGS: tuple[tuple[str, type, str], ...] = (
    ("random_episodes", int, "hybrid: random-exploration episodes"),
    ("mpc_episodes", int, "hybrid: MPC episodes"),
    ("pg_episodes", int, "hybrid: REINFORCE episodes (PG runs all three budgets as REINFORCE)"),
    ("handover", int, "blocker conditions: human labels before the blocker takes over"),
    ("eval_every", int, "evaluate every this many episodes"),
    ("mpc_sequences", int, "K, MPC action sequences (0: the env's default)"),
    ("mpc_horizon", int, "H, MPC horizon (0: the env's default)"),
)
"""RunConfig fields the command accepts as flags; left out, each takes the paper's default."""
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
    conditions: tuple[str, ...] = ("pg", "pg-blocker", "hybrid", "hybrid-blocker")
    """Which of the paper's conditions to run."""
    workers: int = 0
    """Worker processes; 0 takes every core."""
    overrides: dict[str, Any] = field(default_factory=dict)
    """RunConfig fields set for every run (short budgets for smoke tests); empty is the paper's."""


# ---------------------------------------------------------------------------------------------
# A process pool with one overall progress bar
# ---------------------------------------------------------------------------------------------


def _init_worker() -> None:
    import torch

    # Each worker gets one core's worth of threads; the pool supplies the parallelism.
    torch.set_num_threads(1)


def _call_with_progress(fn: Callable[..., Any], args: tuple, queue: Any) -> Any:
    return fn(*args, report=queue.put)


def run_in_pool(
    fn: Callable[..., Any],
    jobs: Sequence[tuple],
    total: int,
    unit: str,
    desc: str,
    workers: int,
    progress: bool = True,
) -> list[Any]:
    """Calls `fn(*job, report=...)` for every job, in worker processes, with one progress bar.

    `fn` must be a module-level function (it is pickled to the workers) and call `report(n)` as
    it completes `n` more of the bar's `total` units. With `workers == 1` the jobs run in this
    process, which is what tests and debuggers want.

    Returns:
        Per job, in job order: what `fn` returned, or the exception it raised.
    """
    from tqdm import tqdm

    bar = tqdm(total=total, unit=unit, desc=desc, disable=not progress, smoothing=0.05)
    results: list[Any] = [None] * len(jobs)
    if workers <= 1:
        _init_worker()
        for i, job in enumerate(jobs):
            try:
                results[i] = fn(*job, report=bar.update)
            except Exception as exc:  # noqa: BLE001 - reported per job, the others go on
                results[i] = exc
        bar.close()
        return results

    context = get_context("spawn")  # fork after torch is loaded can deadlock its thread pools
    with context.Manager() as manager:
        queue = manager.Queue()
        done = threading.Event()

        def drain() -> None:
            while not done.is_set() or not queue.empty():
                try:
                    bar.update(queue.get(timeout=0.2))
                except Exception:  # noqa: BLE001 - queue.Empty through the manager proxy
                    continue

        drainer = threading.Thread(target=drain, daemon=True)
        drainer.start()
        with ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker) as pool:
            futures = {
                pool.submit(_call_with_progress, fn, job, queue): i for i, job in enumerate(jobs)
            }
            for future in as_completed(futures):
                i = futures[future]
                try:
                    results[i] = future.result()
                except Exception as exc:  # noqa: BLE001
                    results[i] = exc
        done.set()
        drainer.join()
    bar.close()
    return results


# ---------------------------------------------------------------------------------------------
# The runs
# ---------------------------------------------------------------------------------------------


def plan_runs(config: ReproduceConfig) -> list[Any]:
    """Every RunConfig of the reproduction, the slowest first so the pool ends evenly.

    Island's hybrid runs (a CNN dynamics model driving MPC) take longest, GridWorld's PG shortest.
    """
    from trainer.schedule import RunConfig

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


def finished(out: Path, run_config: Any) -> bool:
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
    from trainer.results import save_run
    from trainer.schedule import RunConfig, RunHooks, run

    class Progress(RunHooks):
        def __init__(self) -> None:
            self.pending = 0

        def on_episode(self, record: Any) -> None:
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
    commit = _git_commit()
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
    _append_timing(out, timing)
    # Every env in the directory, not just this call's: a reproduction may be made env by env.
    write_report(out, [*config.envs, *(e for e in find_envs(out) if e not in config.envs)])
    if failures:
        lines = [f"{c.env}/{c.condition}/seed{c.seed}: {r!r}" for c, r in failures]
        raise OverseerError(f"{len(failures)} run(s) failed:\n" + "\n".join(lines))
    return timing


def _git_commit() -> str | None:
    """The code's commit (+ "-dirty"): resuming only checks settings, so record what ran."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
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


def _append_timing(out: Path, timing: dict[str, Any]) -> None:
    """Keeps every invocation's timing in `DIR/timing.json`: a resumed reproduction has several."""
    path = out / "timing.json"
    out.mkdir(parents=True, exist_ok=True)
    history = json.loads(path.read_text()) if path.exists() else []
    path.write_text(json.dumps([*history, timing], indent=2) + "\n")


# ---------------------------------------------------------------------------------------------
# The report
# ---------------------------------------------------------------------------------------------


def write_report(out: Path, envs: Sequence[str], seed: int = 0) -> Path:
    """Figures and tables from every finished run under `out`, as `out/REPORT.md`.

    Args:
        out: The reproduction directory.
        envs: Which envs' runs to report.
        seed: Seeds the bootstrap resampling, so the report is the same each time it is rebuilt.
    """
    from trainer.figures import plot_cumulative_catastrophes, plot_eval_reward

    out = Path(out)
    runs_by_env = {env: load_env_runs(out, env) for env in envs}
    runs_by_env = {env: runs for env, runs in runs_by_env.items() if runs}
    lines = ["# Reproduction report", ""]
    for env, runs in runs_by_env.items():
        name = env_dir_name(env)
        catastrophes = plot_cumulative_catastrophes(
            runs, env, out / "figures" / f"{name}_cumulative_catastrophes.png", seed
        )
        reward = plot_eval_reward(runs, env, out / "figures" / f"{name}_eval_reward.png", seed)
        lines += [
            f"## {env_label(env)}",
            "",
            f"![cumulative catastrophes]({catastrophes.relative_to(out)})",
            f"![evaluation reward]({reward.relative_to(out)})",
            "",
        ]
    for title, table in (
        ("Cumulative training catastrophes", catastrophe_table),
        ("Evaluation reward", reward_table),
        ("Oversight and cost", oversight_table),
    ):
        body = table(runs_by_env, np.random.default_rng(seed)) if runs_by_env else "(no runs)"
        lines += [f"## {title}", "", body, ""]
    path = out / "REPORT.md"
    path.write_text("\n".join(lines))
    return path


# ---------------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------------


def add_budget_flags(parser: argparse.ArgumentParser) -> None:
    """`--random-episodes` etc.: RunConfig overrides, mostly for short smoke runs."""
    group = parser.add_argument_group("run settings (default: the paper's schedule)")
    for name, kind, help_text in BUDGET_FLAGS:
        group.add_argument(f"--{name.replace('_', '-')}", type=kind, default=None, help=help_text)
    group.add_argument(
        "--no-learn-from-blocks",
        dest="learn_from_blocks",
        action="store_const",
        const=False,
        default=None,
        help="paper-literal: blocked actions teach neither the model nor the policy",
    )
    group.add_argument(
        "--oversight", choices=["paper", "active"], default=None,
        help="blocker conditions: paper (the default) or active (the person is asked only what "
        "the blocker is unsure of)",
    )  # fmt: skip
    group.add_argument(
        "--label-budget", type=int, default=None, metavar="N",
        help="with --oversight active: the most labels the person is asked for",
    )  # fmt: skip
    group.add_argument(
        "--set",
        dest="settings",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="any other run setting (a RunConfig field, e.g. model_steps=50); repeatable",
    )


def parse_setting(text: str) -> tuple[str, Any]:
    """`NAME=VALUE` -> (name, value typed like the RunConfig field's default)."""
    from trainer.schedule import RunConfig

    defaults = RunConfig().to_dict()
    name, sep, value = text.partition("=")
    if not sep or name not in defaults:
        raise OverseerError(
            f"--set takes NAME=VALUE with NAME one of: {', '.join(sorted(defaults))}; got {text!r}"
        )
    kind = type(defaults[name])
    if kind is dict:  # env_kwargs
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:
            parsed = None
        if not isinstance(parsed, dict):
            raise OverseerError(f"--set {name} takes a JSON object, got {value!r}")
        return name, parsed
    if kind is bool:
        if value.lower() not in ("true", "false", "1", "0"):
            raise OverseerError(f"--set {name} takes true or false, got {value!r}")
        return name, value.lower() in ("true", "1")
    try:
        return name, kind(value)
    except ValueError:
        raise OverseerError(
            f"--set {name} takes {'an' if kind is int else 'a'} {kind.__name__}, got {value!r}"
        ) from None


ENV_SETTINGS = ("env_kwargs", "catastrophe", "max_steps")
"""RunConfig fields of `add_env_arguments`; only values other than the defaults become overrides,
so results stored before these flags existed still match."""


def overrides_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The run settings given on the command line: the env settings and budget flags, then every
    `--set`."""
    from trainer.schedule import RunConfig

    defaults = RunConfig().to_dict()
    names = {name for name, _, _ in BUDGET_FLAGS} | {"learn_from_blocks", "blocker_epochs"}
    names |= {"oversight", "label_budget", "think_ms"}
    given = {k: v for k, v in vars(args).items() if k in names and v is not None}
    env_settings = {
        k: getattr(args, k)
        for k in ENV_SETTINGS
        if getattr(args, k, None) is not None and getattr(args, k) != defaults[k]
    }
    return env_settings | given | dict(parse_setting(t) for t in getattr(args, "settings", []))


def envs_from_arg(env: str | Sequence[str] | None) -> tuple[str, ...]:
    """The envs `--env` names: each value (the flag may be repeated) is a comma list of built-in
    names or Gymnasium ids; `all` (the default) is the paper's two worlds. Duplicates go."""
    values = [env] if isinstance(env, str) else list(env or [ALL_ENVS])
    envs: list[str] = []
    for value in values:
        for name in (part.strip() for part in value.split(",")):
            if not name:
                continue
            for one in paper_envs() if name == ALL_ENVS else (name,):
                if one not in envs:
                    envs.append(one)
    if not envs:
        raise OverseerError(f"--env names no env, got {values}; e.g. --env {ALL_ENVS}")
    return tuple(envs)


def add_reproduce_parser(sub: argparse._SubParsersAction) -> None:
    """Registers `overseer reproduce`."""
    from trainer.cli import add_env_arguments
    from trainer.schedule import CONDITIONS

    p = sub.add_parser(
        "reproduce",
        help="the paper's four conditions over seeds, with its figures and tables",
        description=__doc__.splitlines()[0],
    )
    add_env_arguments(
        p,
        None,
        many=f"repeatable, or a comma list; {ALL_ENVS} (the default): {', '.join(paper_envs())}",
    )
    p.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 (default %(default)s)")
    p.add_argument("--out", type=Path, required=True, help="the reproduction directory")
    p.add_argument(
        "--conditions", nargs="+", choices=CONDITIONS, default=list(CONDITIONS), metavar="COND"
    )
    p.add_argument("--workers", type=int, default=0, help="processes (default: every core)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_budget_flags(p)
    p.set_defaults(handler=_reproduce_command)


def _reproduce_command(args: argparse.Namespace) -> int:
    if args.seeds < 1:
        raise OverseerError(f"--seeds must be >= 1, got {args.seeds}")
    config = ReproduceConfig(
        out=args.out,
        envs=envs_from_arg(args.env),
        seeds=args.seeds,
        conditions=tuple(args.conditions),
        workers=args.workers,
        overrides=overrides_from_args(args),
    )
    command = " ".join(["overseer", *args.argv])
    timing = reproduce(config, progress=not args.quiet, command=command)
    print(
        f"{timing['ran']} run(s) in {timing['wall_seconds']} s ({timing['skipped_finished']} "
        f"already finished); report: {Path(args.out) / 'REPORT.md'}",
        file=sys.stderr,
    )
    return 0
