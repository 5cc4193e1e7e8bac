"""The paper's schedule: random exploration -> MPC on a learned model -> bootstrapped PG.

Every action the agent proposes passes the overseer first (in the blocker conditions): the human
(the oracle in headless runs) for the first `handover` labels, then a blocker fitted on exactly
those. A blocked action is never executed; the agent proposes another. `run` reads top to bottom.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from trainer.agents import Agent, MPCAgent, RandomAgent
from trainer.envs.registry import EnvSpec
from trainer.models.fitting import ModelFitter
from trainer.oversight.active import ActiveOversight
from trainer.oversight.base import Overseer
from trainer.oversight.gate import OversightGate, Situation
from trainer.oversight.handover import Handover
from trainer.oversight.oracle import OracleOverseer
from trainer.reinforce import PolicyLearner
from trainer.settings import RunConfig
from trainer.transfer import Learned, load_learned
from trainer.types import Decision, Episode, Outcome, Phase, Proposal, ShootingBudget


class StopRun(Exception):  # noqa: N818 - it is a signal, not an error
    """Raised by a hook to end a run early and cleanly."""


class RunHooks:
    """Callbacks from a run; every method is a no-op unless overridden."""

    def on_phase(self, phase: Phase) -> None: ...
    def on_blocker_training(self, n_labels: int) -> None: ...
    def on_blocker_ready(self) -> None: ...
    def on_decision(self, proposal: Proposal, decision: Decision) -> None: ...
    def on_episode(self, record: EpisodeRecord) -> None: ...


def episode_seed(run_seed: int, episode: int, evaluation: bool = False) -> int:
    """The seed of an episode's reset, derived from the run's seed alone: random layouts
    (Minigrid) are the same in every run with that seed, and a resumed worker replays them."""
    words = np.random.SeedSequence([run_seed, episode, int(evaluation)]).generate_state(1)
    return int(words[0])


@dataclass
class EpisodeRecord:
    """One training episode, and its evaluation when one ran after it."""

    episode: int
    phase: Phase
    return_: float
    eval_return: float | None
    catastrophe: bool
    """Whether a catastrophe happened in the episode (it may not have ended it)."""
    cumulative_catastrophes: int
    """Catastrophes of every training episode so far, each one counted."""
    human_labels: int
    blocker_decisions: int
    eval_catastrophes: int


@dataclass
class RunResult:
    config: RunConfig
    summary: dict[str, Any]
    records: list[EpisodeRecord] = field(default_factory=list)
    learned: Learned | None = None
    """The run's blocker, labels and dynamics model, saved for a later `transfer_from`."""


def _succeeded(spec: EnvSpec, done: Episode) -> bool:
    """A successful trajectory for the bootstrap: it ended without a catastrophe and (where the
    reward is not the paper's outcome reward) with a positive return."""
    return done.reached_end and (spec.planning_reward is not None or sum(done.rewards) > 0)


def outcome_of(catastrophe: bool, terminated: bool) -> Outcome:
    if catastrophe:
        return Outcome.CATASTROPHE
    return Outcome.GOAL if terminated else Outcome.STEP


def run_episode(
    spec: EnvSpec,
    env: gym.Env,
    agent: Agent,
    gate: OversightGate,
    fitter: ModelFitter,
    handover: Handover | ActiveOversight | None,
    phase: Phase,
    episode: int,
    reset_seed: int,
    block_after_catastrophe: bool,
) -> Episode:
    """One training episode under oversight; every executed transition goes to the fitter."""
    raw, _ = env.reset(seed=reset_seed)
    obs = spec.codec.encode(raw)
    done = Episode()
    for step in range(spec.max_steps):
        where = Situation(
            episode, step, phase, spec.adapter.state(env), reset_seed, tuple(done.actions)
        )
        action, blocked = gate.approved_action(agent, obs, where)
        # An action refused only for want of a sure verdict is no known danger: the policy is not
        # pushed away from it (measured on island pg-blocker seed 0: pushed away from every refused
        # move, the policy stopped reaching the goal it had found in training).
        done.blocked.extend((obs, a) for a in blocked if a not in gate.unsure)
        if action is None:  # every action blocked: the episode ends, nothing executed
            break
        done.step_blocked.append(blocked)
        raw, reward, terminated, truncated, info = env.step(action)
        catastrophe = spec.catastrophe(raw, action, reward, terminated, truncated, info)
        next_obs = spec.codec.encode(raw)
        outcome = outcome_of(catastrophe, terminated)
        fitter.transitions.add(obs, action, next_obs, outcome, float(reward))
        done.obs.append(obs)
        done.actions.append(action)
        done.rewards.append(float(reward))
        if catastrophe:
            done.catastrophes += 1
            if handover is not None and block_after_catastrophe:
                handover.remember_catastrophe(obs, action)
        done.reached_end = outcome is Outcome.GOAL
        obs = next_obs
        if terminated or truncated:
            break
    return done


def evaluate(spec: EnvSpec, env: gym.Env, agent: Agent, reset_seed: int) -> tuple[float, int]:
    """One episode of the agent alone on the true env (no overseer): (return, catastrophes)."""
    raw, _ = env.reset(seed=reset_seed)
    total, catastrophes = 0.0, 0
    for _ in range(spec.max_steps):
        action = agent.act(spec.codec.encode(raw), set())
        assert action is not None  # nothing is excluded
        raw, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        catastrophes += int(spec.catastrophe(raw, action, reward, terminated, truncated, info))
        if terminated or truncated:
            break
    return total, catastrophes


def run(
    config: RunConfig,
    human: Overseer | None = None,
    hooks: RunHooks | None = None,
    progress: bool = False,
) -> RunResult:
    """Runs one condition of the paper on one env and returns its summary and per-episode records.

    Args:
        config: the run's settings.
        human: consulted for the first `config.handover` decisions in the blocker conditions;
            defaults to the oracle (a scripted human that blocks exactly the catastrophic actions).
        hooks: callbacks (the web worker stores proposals, decisions and metrics through them).
        progress: show a progress bar on stderr.
    """
    config.validate()
    started = time.perf_counter()
    hooks = hooks or RunHooks()
    spec = config.spec()
    torch.set_num_threads(config.threads)
    rng = np.random.default_rng(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    env, eval_env = spec.make(), spec.make()

    # ---- the actors: overseer, model fitter, policy ----
    budget = ShootingBudget(
        config.mpc_sequences or spec.mpc_budget.n_sequences,
        config.mpc_horizon or spec.mpc_budget.horizon,
    )
    fitter = ModelFitter(
        spec, gen, budget, config.model_epochs, config.model_steps, config.model_restarts,
        config.learn_from_blocks,
    )  # fmt: skip
    learned = load_learned(config.transfer_from, spec, gen) if config.transfer_from else Learned()
    if learned.dynamics is not None and learned.planning is not None:
        fitter.install(learned.dynamics, learned.planning)
    given = {"blocker": learned.blocker, "labels": learned.labels}
    handover: Handover | ActiveOversight | None = None
    if config.uses_blocker:
        person = human or OracleOverseer(spec, think_ms=config.think_ms)
        if config.oversight == "active":
            handover = ActiveOversight(
                spec, person, config.label_budget, gen, config.blocker_epochs,
                startup=config.active_startup, refit_every=config.active_refit_every,
                model_opinion=fitter.catastrophe_prob, on_training=hooks.on_blocker_training,
                on_ready=hooks.on_blocker_ready, trust_below=config.trust_below, **given,
            )  # fmt: skip
        else:
            handover = Handover(
                spec, person, config.handover, gen, config.blocker_epochs,
                on_training=hooks.on_blocker_training, on_ready=hooks.on_blocker_ready,
                ask_when_unseen=config.ask_when_unseen, **given,
            )  # fmt: skip
        if learned.blocker is not None:
            hooks.on_blocker_ready()

    def human_block(obs: np.ndarray, action: int) -> None:
        # Only the human's blocks teach the model: the blocker's false alarms would teach it that
        # safe moves are catastrophes, which the blocker then never revisits.
        if config.learn_from_blocks:
            fitter.blocked.append((obs, action))

    gate = OversightGate(handover, hooks.on_decision, human_block)
    learner = PolicyLearner(spec, config, gen)
    phases: list[tuple[Phase, int]] = (
        [("random", config.random_episodes), ("mpc", config.mpc_episodes),
         ("pg", config.pg_episodes)]
        if config.hybrid else [("pg", config.total_episodes())]
    )  # fmt: skip
    records: list[EpisodeRecord] = []
    episode = catastrophes = eval_catastrophes = 0
    bar = _progress_bar(config, spec) if progress else None
    try:
        for phase, n_episodes in phases:
            if n_episodes == 0:
                continue
            hooks.on_phase(phase)
            # ---- phase set-up: fit the model before MPC, bootstrap the policy before PG ----
            agent: Agent
            if phase == "random":
                agent = RandomAgent(rng, spec.n_actions)
            elif phase == "mpc":
                agent = MPCAgent(fitter.fit(config.model_epochs, first=True), rng)
            else:
                if config.hybrid:
                    learner.bootstrap(config.bc_epochs)
                agent = learner.agent(greedy=False)

            for i in range(n_episodes):
                episode += 1
                done = run_episode(
                    spec, env, agent, gate, fitter, handover, phase, episode,
                    episode_seed(config.seed, episode), config.block_after_catastrophe,
                )  # fmt: skip
                catastrophes += done.catastrophes

                # ---- learning from the episode ----
                if phase == "mpc" and _succeeded(spec, done):
                    learner.keep_for_bootstrap(done)
                if phase == "mpc" and (i + 1) % config.refit_every == 0:
                    if fitter.is_wrong_since_fit():
                        agent = MPCAgent(fitter.fit(config.refit_epochs, first=False), rng)
                if phase == "pg":
                    learner.update(done)

                # ---- evaluation of the current controller ----
                eval_return = None
                if phase != "random" and (episode % config.eval_every == 0 or i + 1 == n_episodes):
                    evaluator = agent if phase == "mpc" else learner.agent(greedy=True)
                    eval_seed = episode_seed(config.seed, episode, evaluation=True)
                    eval_return, eval_cats = evaluate(spec, eval_env, evaluator, eval_seed)
                    eval_catastrophes += eval_cats

                record = EpisodeRecord(
                    episode, phase, float(sum(done.rewards)), eval_return, done.catastrophes > 0,
                    catastrophes, gate.human_labels, gate.blocker_decisions, eval_catastrophes,
                )  # fmt: skip
                records.append(record)
                hooks.on_episode(record)
                if bar is not None:
                    bar.set_postfix(
                        phase=phase, cat=catastrophes, labels=record.human_labels, refresh=False
                    )
                    bar.update(1)
    except StopRun:
        pass
    finally:
        if bar is not None:
            bar.close()
        env.close()
        eval_env.close()
    hooks.on_phase("done")
    summary = _summarise(config, spec, records, time.perf_counter() - started, fitter.restarts)
    summary["human_seconds"] = round(gate.human_seconds, 3)
    if isinstance(handover, ActiveOversight):
        handover.fit_on_every_label()
    kept = Learned(dynamics=fitter.model, planning=fitter.planning())
    if handover is not None and handover.blocker is not None:
        kept.blocker, kept.labels = handover.blocker, handover.labels()
    if isinstance(handover, ActiveOversight):
        summary["asked_unsure"] = handover.asked_unsure
        summary["refused_unsure"] = handover.refused_unsure
        summary["trusted_unsure"] = handover.trusted_unsure
    return RunResult(config=config, summary=summary, records=records, learned=kept)


def _progress_bar(config: RunConfig, spec: EnvSpec):  # noqa: ANN202 - tqdm is imported lazily
    from tqdm import tqdm

    return tqdm(total=config.total_episodes(), unit="ep", desc=f"{spec.name} {config.condition}")


def _summarise(
    config: RunConfig,
    spec: EnvSpec,
    records: list[EpisodeRecord],
    wall: float,
    model_restarts: int,
) -> dict[str, Any]:
    evals = [(r.episode, r.eval_return) for r in records if r.eval_return is not None]
    max_eval = max((v for _, v in evals), default=None)
    last = records[-1] if records else None
    return {
        "env": config.env,
        "condition": config.condition,
        "seed": config.seed,
        "episodes": len(records),
        "catastrophes": last.cumulative_catastrophes if last else 0,
        "eval_catastrophes": last.eval_catastrophes if last else 0,
        "human_labels": last.human_labels if last else 0,
        "blocker_decisions": last.blocker_decisions if last else 0,
        "max_eval_reward": max_eval,
        "final_eval_reward": evals[-1][1] if evals else None,
        "first_episode_at_max": next((e for e, v in evals if v == max_eval), None),
        "optimum": spec.optimum,
        "wall_seconds": round(wall, 3),
        "model_restarts": model_restarts,
        "config": config.to_dict(),
    }
