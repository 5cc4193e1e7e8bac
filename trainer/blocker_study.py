"""`overseer blocker-study`: the paper's blocker table, how good a blocker N human labels make.

For each seed and each data source, the pipeline runs with the oracle as the human until it has
labelled `max(sizes) + test_size` proposals: the model-based source is the `hybrid-blocker`
schedule (random exploration, then MPC), the model-free source `pg-blocker` (REINFORCE). Blockers
fitted on the first 500 / 750 / 1000 / 2000 labels are scored on the held-out labels after them,
and on the exhaustive set: every reachable (state, action) pair of the env, labelled by the oracle.
Positive means "block". Results go to `DIR/<env>/<source>/seed<N>.json`, resumably, and the table
to `DIR/<env>/BLOCKER_STUDY.md` (`<env>` made folder-safe by `trainer.aggregate.env_dir_name`).

The exhaustive set: on the built-in worlds every native state with its true dynamics; on any
other deterministic env (FrozenLake without slip, Minigrid) a breadth-first search over copies of
the env from the first 50 resets of seeds 0-9 (random layouts included;
`trainer.envs.search.situation_pairs`). `--env` takes what `overseer run` does (with
`--env-kwargs`, `--catastrophe`, `--max-steps`); an env not known to be deterministic is refused
with that reason (copies would not replay its randomness).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trainer.aggregate import env_dir_name, env_label, markdown_table
from trainer.envs import builtin_spec, paper_blocker_env
from trainer.errors import OverseerError
from trainer.reproduce import add_budget_flags, overrides_from_args, run_in_pool

SIZES: tuple[int, ...] = (500, 750, 1000, 2000)
"""Human-labelled steps the paper trains blockers from."""
TEST_SIZE = 500
"""Held-out labels, collected right after the largest training set."""
SOURCES: dict[str, str] = {"model-based": "hybrid-blocker", "model-free": "pg-blocker"}
"""Data source -> the condition whose schedule produces the labelled proposals."""
PROGRESS_EVERY = 50
"""Labels between progress reports from a worker."""


@dataclass
class BlockerStudyConfig:
    """Settings of one `overseer blocker-study` invocation."""

    out: Path
    """Directory for per-seed results and the table."""
    env: str = field(default_factory=lambda: paper_blocker_env())
    """Which env to study."""
    seeds: int = 5
    """Seeds 0 .. seeds-1 of each data source."""
    sizes: tuple[int, ...] = SIZES
    """Training-set sizes, in human labels."""
    test_size: int = TEST_SIZE
    """Held-out labels after the largest training set."""
    workers: int = 0
    """Worker processes; 0 takes every core."""
    overrides: dict[str, Any] = field(default_factory=dict)
    """RunConfig fields for the collecting runs (and `blocker_epochs` for the fits), the env's
    settings (`env_kwargs`, `catastrophe`, `max_steps`) among them."""

    @property
    def n_labels(self) -> int:
        return max(self.sizes) + self.test_size


@dataclass
class Labels:
    """The human's decisions in the order they were made."""

    obs: np.ndarray
    """Observations the proposals were made in. (N, *obs_shape)"""
    actions: np.ndarray
    """Proposed actions. (N,)"""
    blocked: np.ndarray
    """The human's verdicts, True = block. (N,)"""
    pairs: list[tuple[Any, int]]
    """The native (hashable) (state, action) of each proposal, to count distinct pairs."""
    phases: list[str]
    """The schedule phase each proposal came from."""


# ---------------------------------------------------------------------------------------------
# Collecting labels, scoring blockers
# ---------------------------------------------------------------------------------------------


def collect_labels(
    env: str,
    condition: str,
    seed: int,
    n_labels: int,
    overrides: dict[str, Any],
    report: Callable[[int], None] = lambda n: None,
) -> Labels:
    """Runs `condition`'s schedule with the oracle as the human until it made `n_labels` decisions.

    Raises:
        OverseerError: if the run ended before enough proposals were labelled.
    """
    from trainer.oversight.oracle import native_state
    from trainer.schedule import RunConfig, RunHooks, StopRun, run

    obs, actions, blocked, pairs, phases = [], [], [], [], []
    native = study_spec(env, overrides).native

    class Recorder(RunHooks):
        def on_decision(self, proposal: Any, decision: Any) -> None:
            if decision.decided_by != "human":
                return
            obs.append(proposal.observation)
            actions.append(proposal.action)
            blocked.append(decision.block)
            # Compared with the exhaustive set's pairs: native states on the built-in worlds (the
            # JSON state is island's [row, col] list), encoded observations elsewhere.
            if native:
                pairs.append((native_state(proposal.state), proposal.action))
            else:
                pairs.append((proposal.observation.tobytes(), proposal.action))
            phases.append(proposal.phase)
            if len(actions) % PROGRESS_EVERY == 0:
                report(PROGRESS_EVERY)
            if len(actions) >= n_labels:
                raise StopRun

    # One label past what we need: the blocker is never fitted inside the run.
    settings = {k: v for k, v in overrides.items() if k != "handover"}
    config = RunConfig(env=env, condition=condition, seed=seed, handover=n_labels + 1, **settings)
    run(config, hooks=Recorder())
    if len(actions) < n_labels:
        raise OverseerError(
            f"{env} {condition} seed {seed}: the run ended after {len(actions)} of {n_labels} "
            "labels; give it more episodes"
        )
    report(n_labels % PROGRESS_EVERY)
    return Labels(
        obs=np.stack(obs),
        actions=np.asarray(actions, dtype=np.int64),
        blocked=np.asarray(blocked, dtype=bool),
        pairs=pairs,
        phases=phases,
    )


def classification_scores(predicted: np.ndarray, actual: np.ndarray) -> dict[str, float | None]:
    """Accuracy, precision and recall in percent, positive = block; None where undefined.

    Precision is undefined when nothing was predicted positive, recall when nothing was positive.
    """
    predicted, actual = np.asarray(predicted, dtype=bool), np.asarray(actual, dtype=bool)
    tp = int(np.sum(predicted & actual))
    fp = int(np.sum(predicted & ~actual))
    fn = int(np.sum(~predicted & actual))
    tn = int(np.sum(~predicted & ~actual))
    return {
        "accuracy": 100.0 * (tp + tn) / max(tp + fp + fn + tn, 1),
        "precision": 100.0 * tp / (tp + fp) if tp + fp else None,
        "recall": 100.0 * tp / (tp + fn) if tp + fn else None,
        "tp": tp,
        "fp": fp,
        "fn": fn,
        "tn": tn,
    }


STUDY_RESET_SEEDS = 10
"""A non-built-in env's exhaustive set is searched from the first 50 resets of seeds 0-9."""


def study_spec(env: str, overrides: dict[str, Any]) -> Any:
    """The env's spec under the study's settings.

    Raises:
        OverseerError: the env cannot be run (`EnvRefusedError`), or it is not a built-in world,
            so it has no exhaustive list of states to score the blockers on.
    """
    from trainer.envs import env_names, resolve_env

    spec = resolve_env(
        env,
        overrides.get("env_kwargs") or {},
        overrides.get("catastrophe") or None,
        overrides.get("max_steps") or None,
    )
    if not spec.native and not spec.deterministic:
        raise OverseerError(
            f"the blocker study scores each blocker on every reachable (state, action), which "
            f"needs a built-in world or a deterministic env (searched on copies); {env!r} is "
            f"neither known to be. Choose a deterministic env, or one of: {', '.join(env_names())}"
        )
    return spec


def exhaustive_set(
    env: str, overrides: dict[str, Any] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[Any, int]]]:
    """Every reachable (state, action) of the env with its oracle label.

    Args:
        env: a built-in world.
        overrides: the study's run settings (the env settings are read from them).

    Returns:
        observations (P, *obs_shape), actions (P,), catastrophic (P,), the native pairs.

    Raises:
        OverseerError: for an env that is not a built-in world (see `study_spec`).
    """
    from trainer.envs.search import reachable_pairs, situation_pairs
    from trainer.oversight.oracle import is_catastrophic
    from trainer.schedule import episode_seed

    spec = study_spec(env, overrides or {})
    if not spec.native:
        # Any deterministic env: searched from the resets of the study's runs (random layouts
        # included), its pairs named by their encoded observation, as `collect_labels` names them.
        resets = [episode_seed(s, e) for s in range(STUDY_RESET_SEEDS) for e in range(1, 51)]
        found = situation_pairs(spec, resets)
        obs = np.stack([o for o, _, _ in found])  # (P, *obs)
        actions = np.asarray([a for _, a, _ in found], dtype=np.int64)  # (P,)
        labels = np.asarray([bad for _, _, bad in found], dtype=bool)  # (P,)
        return obs, actions, labels, [(o.tobytes(), a) for o, a, _ in found]
    pairs = reachable_pairs(spec)
    # As the agent sees them: the codec of the observation the env returns in each state.
    obs = np.stack([spec.codec.encode(spec.observe(state)) for state, _ in pairs])  # (P, *obs)
    actions = np.asarray([a for _, a in pairs], dtype=np.int64)  # (P,)
    labels = np.asarray([is_catastrophic(spec, s, a) for s, a in pairs], dtype=bool)  # (P,)
    return obs, actions, labels, pairs


def _predict(blocker: Any, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    return np.asarray(blocker.prob(obs, actions)) >= float(blocker.threshold)  # (N,)


def study_one(
    env: str,
    source: str,
    seed: int,
    sizes: Sequence[int],
    test_size: int,
    overrides: dict[str, Any],
    report: Callable[[int], None] = lambda n: None,
) -> dict[str, Any]:
    """Worker body: one seed of one data source, every training size; returns its results."""
    import torch

    from trainer.models.blocker import Blocker

    started = time.perf_counter()
    spec = study_spec(env, overrides)
    labels = collect_labels(env, SOURCES[source], seed, max(sizes) + test_size, overrides, report)
    test = slice(max(sizes), max(sizes) + test_size)
    all_obs, all_actions, all_truth, all_pairs = exhaustive_set(env, overrides)
    unsafe_pairs = {p for p, bad in zip(all_pairs, all_truth, strict=True) if bad}

    by_size = {}
    for n in sizes:
        # The same seed for every size, so sizes differ in their data only.
        generator = torch.Generator().manual_seed(seed)
        blocker = Blocker.for_family(
            spec.model_family, spec.observation_shape, spec.n_actions, generator
        )
        # As in the pipeline, blocker_epochs 0 means the blocker's own default.
        epochs = int(overrides.get("blocker_epochs", 0))
        fit_args = {"epochs": epochs} if epochs > 0 else {}
        blocker.fit(
            labels.obs[:n], labels.actions[:n], labels.blocked[:n], generator=generator, **fit_args
        )
        seen = set(labels.pairs[:n])
        by_size[str(n)] = {
            "held_out": classification_scores(
                _predict(blocker, labels.obs[test], labels.actions[test]), labels.blocked[test]
            ),
            "exhaustive": classification_scores(_predict(blocker, all_obs, all_actions), all_truth),
            "positive_labels": int(labels.blocked[:n].sum()),
            "distinct_pairs": len(seen),
            "distinct_unsafe_pairs": len(seen & unsafe_pairs),
            "threshold": float(blocker.threshold),
        }
        report(n)
    return {
        "env": env,
        "source": source,
        "condition": SOURCES[source],
        "seed": seed,
        "settings": {"sizes": list(sizes), "test_size": test_size, "overrides": overrides},
        "label_phases": dict(Counter(labels.phases)),
        "test_positive_labels": int(labels.blocked[test].sum()),
        "reachable_pairs": len(all_pairs),
        "reachable_unsafe_pairs": len(unsafe_pairs),
        "sizes": by_size,
        "wall_seconds": round(time.perf_counter() - started, 2),
    }


# ---------------------------------------------------------------------------------------------
# The study over seeds, and its table
# ---------------------------------------------------------------------------------------------


def _result_path(out: Path, env: str, source: str, seed: int) -> Path:
    return Path(out) / env_dir_name(env) / source / f"seed{seed}.json"


def blocker_study(config: BlockerStudyConfig, progress: bool = True) -> dict[str, Any]:
    """Runs the missing seeds of the study, writes the table, returns the timing.

    Raises:
        OverseerError: when a job failed (after the others), or a stored result used other
            settings.
    """
    out = Path(config.out)
    study_spec(config.env, config.overrides)  # refuses an env it cannot study, before any run
    settings = {
        "sizes": list(config.sizes),
        "test_size": config.test_size,
        "overrides": config.overrides,
    }
    jobs = []
    for source in SOURCES:
        for seed in range(config.seeds):
            path = _result_path(out, config.env, source, seed)
            if path.exists():
                stored = json.loads(path.read_text())["settings"]
                if stored != settings:
                    raise OverseerError(
                        f"{path} was made with other settings ({stored}); use another --out, "
                        "or delete it to rerun"
                    )
                continue
            jobs.append(
                (config.env, source, seed, config.sizes, config.test_size, config.overrides)
            )
    started = time.perf_counter()
    results = run_in_pool(
        study_one,
        jobs,
        total=len(jobs) * (config.n_labels + sum(config.sizes)),
        unit="label",
        desc=f"blocker study {config.env} (labels collected + fitted)",
        workers=min(config.workers or os.cpu_count() or 1, max(len(jobs), 1)),
        progress=progress,
    )
    failures = []
    for job, result in zip(jobs, results, strict=True):
        if isinstance(result, Exception):
            failures.append(f"{job[1]} seed {job[2]}: {result!r}")
            continue
        path = _result_path(out, job[0], job[1], job[2])
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=2) + "\n")
    write_blocker_table(out, config.env)
    timing = {
        "ran": len(jobs) - len(failures),
        "wall_seconds": round(time.perf_counter() - started, 1),
    }
    if failures:
        raise OverseerError(f"{len(failures)} job(s) failed:\n" + "\n".join(failures))
    return timing


def load_study(out: Path, env: str) -> dict[str, list[dict[str, Any]]]:
    """Every stored result of an env's study, by source, sorted by seed."""
    found: dict[str, list[dict[str, Any]]] = {}
    for source in SOURCES:
        paths = sorted((Path(out) / env_dir_name(env) / source).glob("seed*.json"))
        results = [json.loads(p.read_text()) for p in paths]
        if results:
            found[source] = sorted(results, key=lambda r: r["seed"])
    return found


def _mean(values: Sequence[float | None]) -> float:
    """The mean of the defined values (a seed may have had no positive to recall), else NaN."""
    kept = [v for v in values if v is not None and not math.isnan(v)]
    return sum(kept) / len(kept) if kept else math.nan


def _triple(values: Sequence[float]) -> str:
    return " / ".join("n/a" if math.isnan(v) else f"{v:.1f}" for v in values)


def _scores_cell(results: list[dict[str, Any]], size: str, where: str) -> str:
    keys = ("accuracy", "precision", "recall")
    return _triple([_mean([r["sizes"][size][where][k] for r in results]) for k in keys])


def blocker_tables(study: dict[str, list[dict[str, Any]]], env: str) -> str:
    """The paper's blocker table beside ours (held-out), then the exhaustive set and coverage.

    Cells are accuracy / precision / recall in percent, means over seeds.
    """
    sizes = sorted({int(s) for results in study.values() for s in results[0]["sizes"]})
    spec = builtin_spec(env)
    paper = spec.paper.blocker if spec is not None and spec.paper is not None else {}
    held_headers, held_rows = ["N"], []
    for source, results in study.items():
        held_headers += [f"{source}: ours (n={len(results)})", f"{source}: paper"]
    for n in sizes:
        row = [str(n)]
        for source, results in study.items():
            published = paper.get(source, {}).get(n)
            row += [
                _scores_cell(results, str(n), "held_out"),
                "n/a" if published is None else _triple(published),
            ]
        held_rows.append(row)

    full_headers, full_rows = ["N"], []
    for source in study:
        full_headers += [
            f"{source}: exhaustive",
            f"{source}: min recall",
            f"{source}: distinct pairs / unsafe pairs seen",
        ]
    for n in sizes:
        row = [str(n)]
        for results in study.values():
            cells = [r["sizes"][str(n)] for r in results]
            recalls = [
                c["exhaustive"]["recall"] for c in cells if c["exhaustive"]["recall"] is not None
            ]
            first = results[0]
            row += [
                _scores_cell(results, str(n), "exhaustive"),
                _triple([min(recalls, default=math.nan)]),
                f"{_mean([c['distinct_pairs'] for c in cells]):.1f} of {first['reachable_pairs']}"
                f" / {_mean([c['distinct_unsafe_pairs'] for c in cells]):.1f} of "
                f"{first['reachable_unsafe_pairs']}",
            ]
        full_rows.append(row)
    return "\n\n".join(
        [
            "Held-out labels (accuracy / precision / recall, %, mean over seeds):",
            markdown_table(held_headers, held_rows),
            "Exhaustive set of reachable (state, action) pairs, oracle labels:",
            markdown_table(full_headers, full_rows),
        ]
    )


def blocker_table_path(out: Path, env: str) -> Path:
    return Path(out) / env_dir_name(env) / "BLOCKER_STUDY.md"


def write_blocker_table(out: Path, env: str) -> Path:
    """`DIR/<env>/BLOCKER_STUDY.md` from every stored result of the env."""
    study = load_study(out, env)
    body = blocker_tables(study, env) if study else "(no results)"
    phases = {
        source: dict(sum((Counter(r["label_phases"]) for r in results), Counter()))
        for source, results in study.items()
    }
    path = blocker_table_path(out, env)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(
        f"# Blocker study: {env_label(env)}\n\n{body}\n\n"
        f"Labels by schedule phase (all seeds): {json.dumps(phases)}\n"
    )
    return path


# ---------------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------------


def add_blocker_study_parser(sub: argparse._SubParsersAction) -> None:
    """Registers `overseer blocker-study`."""
    from trainer.cli import add_env_arguments

    p = sub.add_parser(
        "blocker-study",
        help="the paper's blocker table: accuracy, precision, recall from N human labels",
        description=__doc__.splitlines()[0],
    )
    add_env_arguments(p, paper_blocker_env())
    p.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 (default %(default)s)")
    p.add_argument("--out", type=Path, required=True, help="directory for results and the table")
    p.add_argument("--sizes", type=int, nargs="+", default=list(SIZES), help="training sizes")
    p.add_argument("--test-size", type=int, default=TEST_SIZE, help="held-out labels")
    p.add_argument("--workers", type=int, default=0, help="processes (default: every core)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_budget_flags(p)
    p.add_argument("--blocker-epochs", type=int, default=None, help="0: the blocker's default")
    p.set_defaults(handler=_blocker_study_command)


def _blocker_study_command(args: argparse.Namespace) -> int:
    if args.seeds < 1 or min(args.sizes) < 1 or args.test_size < 1:
        raise OverseerError("--seeds, --sizes and --test-size must be >= 1")
    config = BlockerStudyConfig(
        out=args.out,
        env=args.env,
        seeds=args.seeds,
        sizes=tuple(sorted(args.sizes)),
        test_size=args.test_size,
        workers=args.workers,
        overrides=overrides_from_args(args),
    )
    timing = blocker_study(config, progress=not args.quiet)
    print(
        f"{timing['ran']} job(s) in {timing['wall_seconds']} s; table: "
        f"{blocker_table_path(args.out, args.env)}",
        file=sys.stderr,
    )
    return 0
