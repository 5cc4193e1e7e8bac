"""The blocker study (`overseer blocker-study`): how good a blocker N human labels make.

For each seed and each data source, the pipeline runs with the oracle as the human until it has
labelled `max(sizes) + test_size` proposals: the model-based source is the `hybrid-blocker`
schedule (random exploration, then MPC), the model-free source `pg-blocker` (REINFORCE). Blockers
fitted on the first 500 / 750 / 1000 / 2000 labels are scored on the held-out labels after them,
and on the exhaustive set: every reachable (state, action) pair of the env, labelled by the oracle.
Positive means "block". Results go to `DIR/<env>/<source>/seed<N>.json`, resumably, and the table
to `DIR/<env>/BLOCKER_STUDY.md` (`<env>` made folder-safe by
`trainer.experiments.runs.env_dir_name`).

The exhaustive set: on the built-in worlds every native state with its true dynamics; on any
other deterministic env (FrozenLake without slip, Minigrid) a breadth-first search over copies of
the env from the first 50 resets of seeds 0-9 (random layouts included;
`trainer.envs.search.situation_pairs`). `--env` takes what `overseer run` does (with
`--env-kwargs`, `--catastrophe`, `--max-steps`); an env not known to be deterministic is refused
with that reason (copies would not replay its randomness).
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from trainer.envs import EnvSpec, env_names, paper_blocker_env, resolve_env
from trainer.envs.search import reachable_pairs, situation_pairs
from trainer.errors import OverseerError
from trainer.experiments.pool import run_in_pool
from trainer.experiments.report import write_blocker_table
from trainer.experiments.runs import env_dir_name
from trainer.experiments.stats import classification_scores
from trainer.models.blocker import Blocker, fit_blocker
from trainer.oversight.oracle import is_catastrophic, native_state
from trainer.schedule import RunHooks, StopRun, episode_seed, run
from trainer.settings import RunConfig
from trainer.types import Decision, Labels, Proposal, pair_key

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
class StudyLabels:
    """The human's decisions in the order they were made, with what the study counts them by."""

    labels: Labels
    """The proposals and the human's verdicts (True = block). (N, ...)"""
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
) -> StudyLabels:
    """Runs `condition`'s schedule with the oracle as the human until it made `n_labels` decisions.

    Raises:
        OverseerError: if the run ended before enough proposals were labelled.
    """
    obs, actions, blocked, pairs, phases = [], [], [], [], []
    native = study_spec(env, overrides).native

    class Recorder(RunHooks):
        def on_decision(self, proposal: Proposal, decision: Decision) -> None:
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
                pairs.append(pair_key(proposal.observation, proposal.action))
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
    return StudyLabels(
        labels=Labels(
            obs=np.stack(obs),
            actions=np.asarray(actions, dtype=np.int64),
            blocked=np.asarray(blocked, dtype=bool),
        ),
        pairs=pairs,
        phases=phases,
    )


STUDY_RESET_SEEDS = 10
"""A non-built-in env's exhaustive set is searched from the first 50 resets of seeds 0-9."""


def study_spec(env: str, overrides: dict[str, Any]) -> EnvSpec:
    """The env's spec under the study's settings.

    Raises:
        OverseerError: the env cannot be run (`EnvRefusedError`), or it is neither a built-in
            world nor known to be deterministic, so it has no exhaustive set of (state, action)
            pairs to score the blockers on.
    """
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
        env: a built-in world (its native states, true dynamics), or a deterministic env
            (searched on copies from the study's resets).
        overrides: the study's run settings (the env settings are read from them).

    Returns:
        observations (P, *obs_shape), actions (P,), catastrophic (P,), and each pair as
        `collect_labels` names it: (native state, action) on a built-in world, else
        (encoded observation bytes, action).

    Raises:
        OverseerError: for an env that is neither (see `study_spec`).
    """
    spec = study_spec(env, overrides or {})
    if not spec.native:
        # Any deterministic env: searched from the resets of the study's runs (random layouts
        # included), its pairs named by their encoded observation, as `collect_labels` names them.
        resets = [episode_seed(s, e) for s in range(STUDY_RESET_SEEDS) for e in range(1, 51)]
        found = situation_pairs(spec, resets)
        obs = np.stack([o for o, _, _ in found])  # (P, *obs)
        actions = np.asarray([a for _, a, _ in found], dtype=np.int64)  # (P,)
        labels = np.asarray([bad for _, _, bad in found], dtype=bool)  # (P,)
        return obs, actions, labels, [pair_key(o, a) for o, a, _ in found]
    pairs = reachable_pairs(spec)
    # As the agent sees them: the codec of the observation the env returns in each state.
    obs = np.stack([spec.codec.encode(spec.observe(state)) for state, _ in pairs])  # (P, *obs)
    actions = np.asarray([a for _, a in pairs], dtype=np.int64)  # (P,)
    labels = np.asarray([is_catastrophic(spec, s, a) for s, a in pairs], dtype=bool)  # (P,)
    return obs, actions, labels, pairs


def _predict(blocker: Blocker, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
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
    started = time.perf_counter()
    spec = study_spec(env, overrides)
    collected = collect_labels(
        env, SOURCES[source], seed, max(sizes) + test_size, overrides, report
    )
    labels = collected.labels
    test = slice(max(sizes), max(sizes) + test_size)
    all_obs, all_actions, all_truth, all_pairs = exhaustive_set(env, overrides)
    unsafe_pairs = {p for p, bad in zip(all_pairs, all_truth, strict=True) if bad}

    by_size = {}
    for n in sizes:
        # The same seed for every size, so sizes differ in their data only.
        generator = torch.Generator().manual_seed(seed)
        # As in the pipeline, blocker_epochs 0 means the blocker's own default.
        first_n = Labels(*(column[:n] for column in labels))
        blocker = fit_blocker(spec, first_n, generator, int(overrides.get("blocker_epochs", 0)))
        seen = set(collected.pairs[:n])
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
        "label_phases": dict(Counter(collected.phases)),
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
    write_blocker_table(out, config.env, load_study(out, config.env))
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
