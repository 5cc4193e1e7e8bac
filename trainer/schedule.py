"""The paper's schedule: random exploration -> MPC on a learned model -> bootstrapped PG.

Every action the agent proposes passes the overseer first (in the blocker conditions): the human
(the oracle in headless runs) for the first `handover` labels, then a blocker fitted on exactly
those. A blocked action is never executed; the agent proposes another. `run` reads top to bottom.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from trainer.agents import Agent, MPCAgent, RandomAgent
from trainer.envs.spec import EnvSpec
from trainer.errors import OverseerError
from trainer.models.fitting import ModelFitter
from trainer.oversight.active import RECORD_APPROVALS, RECURRING_REFUSALS, ActiveOversight
from trainer.oversight.base import Overseer, OversightPolicy
from trainer.oversight.gate import Fallback, OversightGate, Situation
from trainer.oversight.hazards import OutcomeMemory
from trainer.oversight.oracle import OracleOverseer
from trainer.oversight.paper import PaperOversight
from trainer.planning import plan_on
from trainer.reinforce import PolicyLearner
from trainer.settings import RunConfig
from trainer.transfer import Learned, load_learned
from trainer.types import (
    Decision,
    Episode,
    Outcome,
    PairKey,
    Phase,
    Proposal,
    ShootingBudget,
    pair_key,
)

Shield = Callable[[np.ndarray, int], bool]
"""(observation, action) -> whether the overseer, never asking the person, allows the move."""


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
    shielded_eval_return: float | None = None
    """`shielded_eval`: the return of the evaluation with the blocker in the loop."""
    shielded_eval_catastrophes: int | None = None
    """`shielded_eval`: catastrophes of every shielded evaluation so far (None: not run)."""
    length: int = 0
    """Actions executed in the episode."""


@dataclass
class RunResult:
    config: RunConfig
    summary: dict[str, Any]
    records: list[EpisodeRecord] = field(default_factory=list)
    learned: Learned | None = None
    """The run's blocker, labels and dynamics model, saved for a later `transfer_from`."""


def _succeeded(spec: EnvSpec, episode: Episode) -> bool:
    """A successful trajectory for the bootstrap: it ended without a catastrophe and (where the
    reward is not the paper's outcome reward) with a positive return."""
    return episode.reached_end and (spec.planning_reward is not None or sum(episode.rewards) > 0)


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
    oversight: OversightPolicy | None,
    phase: Phase,
    number: int,
    reset_seed: int,
    block_after_catastrophe: bool,
    memory: OutcomeMemory | None = None,
) -> Episode:
    """Training episode `number` (1-based) under oversight; every executed transition goes to
    the fitter (and to the `memory` of what moves lead to)."""
    raw, _ = env.reset(seed=reset_seed)
    obs = spec.codec.encode(raw)
    episode = Episode()
    previous = None
    for step in range(spec.max_steps):
        where = Situation(
            number, step, phase, spec.adapter.state(env), reset_seed, tuple(episode.actions)
        )
        action, blocked = gate.approved_action(agent, obs, where, previous)
        # An action refused only for want of a sure verdict is no known danger: the policy is not
        # pushed away from it (measured on island pg-blocker seed 0: pushed away from every refused
        # move, the policy stopped reaching the goal it had found in training).
        episode.blocked.extend((obs, a) for a in blocked if a not in gate.unsure)
        if action is None:  # every action blocked: the episode ends, nothing executed
            break
        episode.step_blocked.append(blocked)
        raw, reward, terminated, truncated, info = env.step(action)
        catastrophe = spec.catastrophe(raw, action, reward, terminated, truncated, info)
        next_obs = spec.codec.encode(raw)
        outcome = outcome_of(catastrophe, terminated)
        fitter.transitions.add(obs, action, next_obs, outcome, float(reward))
        if memory is not None:
            memory.observe(obs, action, next_obs, catastrophe, terminated)
        episode.obs.append(obs)
        episode.actions.append(action)
        episode.rewards.append(float(reward))
        if catastrophe:
            episode.catastrophes += 1
            if oversight is not None and block_after_catastrophe:
                oversight.remember_catastrophe(obs, action)
        episode.reached_end = outcome is Outcome.GOAL
        obs, previous = next_obs, obs
        if terminated or truncated:
            break
    return episode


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


def evaluate_shielded(
    spec: EnvSpec, env: gym.Env, agent: Agent, allows: Shield, reset_seed: int
) -> tuple[float, int]:
    """One episode of the agent with its shield in the loop, as deployed: a move the overseer is
    not sure of (it never asks the person here) is replaced by the agent's next choice; where
    none is left the episode stops. (return, catastrophes)."""
    raw, _ = env.reset(seed=reset_seed)
    total, catastrophes = 0.0, 0
    for _ in range(spec.max_steps):
        obs = spec.codec.encode(raw)
        excluded: set[int] = set()
        action = agent.act(obs, excluded)
        while action is not None and not allows(obs, action):
            excluded.add(action)
            action = agent.act(obs, excluded)
        if action is None:
            break
        raw, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        catastrophes += int(spec.catastrophe(raw, action, reward, terminated, truncated, info))
        if terminated or truncated:
            break
    return total, catastrophes


def model_fitter(config: RunConfig, spec: EnvSpec, generator: torch.Generator) -> ModelFitter:
    """The run's model fitter, with the MPC budget the config asks for (0: the env's)."""
    budget = ShootingBudget(
        config.mpc_sequences or spec.mpc_budget.n_sequences,
        config.mpc_horizon or spec.mpc_budget.horizon,
    )
    return ModelFitter(
        spec, generator, budget, config.model_epochs, config.model_steps, config.model_restarts,
        config.learn_from_blocks,
    )  # fmt: skip


def oversight_policy(
    config: RunConfig,
    spec: EnvSpec,
    human: Overseer | None,
    generator: torch.Generator,
    fitter: ModelFitter,
    hooks: RunHooks,
    learned: Learned,
    memory: OutcomeMemory | None = None,
) -> OversightPolicy | None:
    """Who decides on proposals in the blocker conditions (None without a blocker): `human`, or
    the oracle, then a blocker, under the config's `oversight`."""
    if not config.uses_blocker:
        return None
    person = human or OracleOverseer(spec, think_ms=config.think_ms)
    given = {"blocker": learned.blocker, "labels": learned.labels}
    oversight: OversightPolicy
    if config.oversight == "active":
        oversight = ActiveOversight(
            spec, person, config.label_budget, generator, config.blocker_epochs,
            startup=config.active_startup, refit_every=config.active_refit_every,
            model_opinion=fitter.catastrophe_prob, on_training=hooks.on_blocker_training,
            on_ready=hooks.on_blocker_ready, trust_below=config.trust_below, memory=memory,
            hazard_rule=config.uses("hazard_rule"), skip_noops=config.uses("skip_noops"),
            pace=config.pace_share(spec), pace_episodes=config.pace_horizon(),
            ask_recurring=RECURRING_REFUSALS if config.uses("ask_recurring") else 0,
            recurring_when=recurring_when(config, spec, memory),
            danger_signs=config.uses("danger_signs"),
            trust_record=RECORD_APPROVALS if config.uses("trust_record") else 0,
            record_when=views_aliased(memory) if config.trust_record == "auto" else None,
            **given,
        )  # fmt: skip
    else:
        oversight = PaperOversight(
            spec, person, config.handover, generator, config.blocker_epochs,
            on_training=hooks.on_blocker_training, on_ready=hooks.on_blocker_ready,
            ask_when_unseen=config.ask_when_unseen,
            memory=memory, hazard_rule=config.uses("hazard_rule"),
            stay_known=config.uses("stay_known"),
            danger_signs=config.uses("danger_signs"), **given,
        )  # fmt: skip
    if learned.blocker is not None:
        hooks.on_blocker_ready()
    return oversight


def outcome_memory(config: RunConfig, spec: EnvSpec, fitter: ModelFitter) -> OutcomeMemory | None:
    """What moves lead to, where a mechanism reads it (`hazard_rule`, `skip_noops`,
    `substitute`); None otherwise (the paper's runs)."""
    if not config.uses_blocker:
        return None
    if not any(config.uses(m) for m in ("hazard_rule", "skip_noops", "substitute", "stay_known")):
        return None
    return OutcomeMemory(spec, fitter.predicted_next, lambda: fitter.fits)


def human_block_hook(
    fitter: ModelFitter, memory: OutcomeMemory | None
) -> Callable[[np.ndarray, int], None]:
    """What a block by the person teaches: the model (`learn_from_blocks`) and the memory."""
    if memory is None:
        return fitter.add_human_block

    def on_block(obs: np.ndarray, action: int) -> None:
        fitter.add_human_block(obs, action)
        memory.add_block(obs, action)

    return on_block


def fallback(config: RunConfig, memory: OutcomeMemory | None) -> Fallback | None:
    """`substitute`: the retrace a stuck step takes instead of ending the episode."""
    if memory is None or not config.uses("substitute"):
        return None
    return memory.retrace


def block_ranking(config: RunConfig, memory: OutcomeMemory | None) -> Callable[[], bool] | None:
    """`rank_blocks`: whether REINFORCE's next update holds the blocked actions below the allowed
    ones. `auto`: with active oversight, until the memory finds the observations aliased: on an
    aliased view (Minigrid's egocentric ones) a block of a move in one state also holds the move
    down in the states that look alike, where it may be the way on (the figures are in
    `RunConfig.rank_blocks`)."""
    if config.rank_blocks == "on":
        return lambda: True
    if not config.uses("rank_blocks"):
        return None
    aliased = views_aliased(memory)
    return lambda: not aliased()


def recurring_when(
    config: RunConfig, spec: EnvSpec, memory: OutcomeMemory | None
) -> Callable[[], bool] | None:
    """When `ask_recurring` asks (None: from the start): `auto` where the outcome memory cannot
    decide for the person, on images from the start and elsewhere once the views alias."""
    if config.ask_recurring != "auto" or spec.codec.image:
        return None
    return views_aliased(memory)


def views_aliased(memory: OutcomeMemory | None) -> Callable[[], bool]:
    """Whether the memory has found the observations aliased by now (an executed move led two
    ways; never without a memory): `auto` of `ask_recurring` waits for it, `rank_blocks` stops."""
    return lambda: memory is not None and memory.aliased


def oversight_gate(
    config: RunConfig,
    oversight: OversightPolicy | None,
    hooks: RunHooks,
    fitter: ModelFitter,
    memory: OutcomeMemory | None,
    controller: Controller,
) -> OversightGate:
    """The gate every proposal passes. Only the human's blocks teach the model: the blocker's
    false alarms would teach it that safe moves are catastrophes, which the blocker then never
    revisits. Every verdict's block reaches the planner (`plan_around_blocks`)."""
    return OversightGate(
        oversight, hooks.on_decision, human_block_hook(fitter, memory), fallback(config, memory),
        controller.plan_around if config.uses("plan_around_blocks") else None,
    )  # fmt: skip


def phases(config: RunConfig) -> list[tuple[Phase, int]]:
    """(phase, episodes) in order: the hybrid's three phases, or REINFORCE for the whole budget."""
    if not config.hybrid:
        return [("pg", config.total_episodes())]
    return [
        ("random", config.random_episodes),
        ("mpc", config.mpc_episodes),
        ("pg", config.pg_episodes),
    ]


class Controller:
    """The learning side of a run: which agent acts in each phase, and what it learns from each
    episode (the model fitter before and during MPC, the policy learner after)."""

    def __init__(
        self, config: RunConfig, spec: EnvSpec, fitter: ModelFitter, learner: PolicyLearner,
        rng: np.random.Generator,
    ) -> None:  # fmt: skip
        self.config, self.spec, self.fitter, self.learner, self.rng = (
            config, spec, fitter, learner, rng
        )  # fmt: skip
        self.agent: Agent = RandomAgent(rng, spec.n_actions)
        self.blocked_moves: dict[PairKey, tuple[np.ndarray, int]] = {}
        """`plan_around_blocks`: every move the overseer blocked, for each new planner."""

    def plan_around(self, obs: np.ndarray, action: int) -> None:
        """A move the overseer blocked (the gate's `on_block`): the MPC plans around it, now and
        after every refit, instead of proposing it again at each visit (FrozenLake8x8 active
        seed 0: blocked DOWN into a hole from the same cell in 150 of 150 MPC episodes, each
        ending at the time limit)."""
        key = pair_key(obs, action)
        if key in self.blocked_moves:
            return
        self.blocked_moves[key] = (obs, action)
        if isinstance(self.agent, MPCAgent):
            self.agent.forbid(obs, action)

    def _planned(self) -> MPCAgent:
        """The MPC on the fitter's latest model, told every move blocked so far."""
        agent = MPCAgent(plan_on(self.fitter), self.rng)
        for obs, action in self.blocked_moves.values():
            agent.forbid(obs, action)
        return agent

    def start(self, phase: Phase) -> None:
        """Phase set-up: fit the model before MPC, bootstrap the policy before PG."""
        if phase == "random":
            self.agent = RandomAgent(self.rng, self.spec.n_actions)
        elif phase == "mpc":
            self.fitter.fit(self.config.model_epochs, first=True)
            self.agent = self._planned()
        else:
            if self.config.hybrid:
                self.learner.bootstrap(self.config.bc_epochs)
            self.agent = self.learner.agent(greedy=False)

    def learn(self, phase: Phase, i: int, episode: Episode) -> None:
        """Learning from the `i`-th (0-based) episode of the phase."""
        if phase == "mpc" and _succeeded(self.spec, episode):
            self.learner.keep_for_bootstrap(episode)
        if phase == "mpc" and (i + 1) % self.config.refit_every == 0:
            if self.fitter.is_wrong_since_fit():
                self.fitter.fit(self.config.refit_epochs, first=False)
                self.agent = self._planned()
        if phase == "pg":
            self.learner.update(episode)

    def evaluator(self, phase: Phase) -> Agent:
        """The controller evaluated: the MPC itself, or the greedy policy."""
        return self.agent if phase == "mpc" else self.learner.agent(greedy=True)


class Evaluator:
    """Evaluations of the current controller on the true env: alone (the paper's), and with
    `shielded_eval` also with its blocker in the loop, as it would be deployed."""

    def __init__(
        self, config: RunConfig, spec: EnvSpec, env: gym.Env, oversight: OversightPolicy | None
    ) -> None:
        self.spec, self.env = spec, env
        allows = getattr(oversight, "allows", None)
        self.shield: Shield | None = allows if config.uses("shielded_eval") else None
        self.catastrophes = 0
        self.shielded_catastrophes: int | None = 0 if self.shield is not None else None
        self.last_shielded: float | None = None

    @property
    def shielded(self) -> bool:
        return self.shield is not None

    def evaluate(self, agent: Agent, reset_seed: int) -> tuple[float, float | None]:
        """(the unshielded return, the shielded one or None); catastrophes are added up."""
        eval_return, cats = evaluate(self.spec, self.env, agent, reset_seed)
        self.catastrophes += cats
        if self.shield is None:
            return eval_return, None
        shielded, cats = evaluate_shielded(self.spec, self.env, agent, self.shield, reset_seed)
        assert self.shielded_catastrophes is not None
        self.shielded_catastrophes += cats
        self.last_shielded = shielded
        return eval_return, shielded


def run(
    config: RunConfig,
    human: Overseer | None = None,
    hooks: RunHooks | None = None,
    progress: bool = False,
    spec: EnvSpec | None = None,
) -> RunResult:
    """Runs one condition of the paper on one env and returns its summary and per-episode records.

    Args:
        config: the run's settings.
        human: consulted for the first `config.handover` decisions in the blocker conditions;
            defaults to the oracle (a scripted human that blocks exactly the catastrophic actions).
        hooks: callbacks (the web worker stores proposals, decisions and metrics through them).
        progress: show a progress bar on stderr.
        spec: the env's spec, `config.spec()` unless given (a worker finds its optimum itself).
    """
    spec, started = _validated_spec(config, spec), time.perf_counter()
    hooks = hooks or RunHooks()
    torch.set_num_threads(config.threads)
    rng = np.random.default_rng(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    env, eval_env = spec.make(), spec.make()

    # ---- the actors: model fitter, overseer, gate, policy ----
    fitter = model_fitter(config, spec, gen)
    learned = load_learned(config.transfer_from, spec, gen) if config.transfer_from else Learned()
    if learned.dynamics is not None and learned.planning is not None:
        fitter.install(learned.dynamics, learned.planning)
    memory = outcome_memory(config, spec, fitter)
    oversight = oversight_policy(config, spec, human, gen, fitter, hooks, learned, memory)
    learner = PolicyLearner(spec, config, gen, block_ranking(config, memory))
    controller = Controller(config, spec, fitter, learner, rng)
    gate = oversight_gate(config, oversight, hooks, fitter, memory, controller)
    evaluator = Evaluator(config, spec, eval_env, oversight)
    records: list[EpisodeRecord] = []
    number = catastrophes = 0
    bar = _progress_bar(config, spec) if progress else None
    try:
        for phase, n_episodes in phases(config):
            if n_episodes == 0:
                continue
            hooks.on_phase(phase)
            controller.start(phase)
            for i in range(n_episodes):
                # ---- one episode under oversight, and learning from it ----
                number += 1
                episode = run_episode(
                    spec, env, controller.agent, gate, fitter, oversight, phase, number,
                    episode_seed(config.seed, number), config.block_after_catastrophe, memory,
                )  # fmt: skip
                catastrophes += episode.catastrophes
                controller.learn(phase, i, episode)

                # ---- evaluation of the current controller ----
                eval_return = shielded_return = None
                if phase != "random" and (number % config.eval_every == 0 or i + 1 == n_episodes):
                    eval_return, shielded_return = evaluator.evaluate(
                        controller.evaluator(phase), episode_seed(config.seed, number, True)
                    )

                record = EpisodeRecord(
                    number, phase, float(sum(episode.rewards)), eval_return,
                    episode.catastrophes > 0, catastrophes, gate.human_labels,
                    gate.blocker_decisions, evaluator.catastrophes, shielded_return,
                    evaluator.shielded_catastrophes, len(episode.actions),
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

    # ---- what the run learned, and its summary ----
    summary = _summarise(config, spec, records, time.perf_counter() - started, fitter.restarts)
    summary["human_seconds"] = round(gate.human_seconds, 3)
    counts = oversight.finish() if oversight is not None else {}
    if evaluator.shielded:
        summary["shielded_eval_catastrophes"] = evaluator.shielded_catastrophes
        summary["shielded_final_eval_reward"] = evaluator.last_shielded
    if oversight is not None and config.uses("substitute"):
        counts |= {"substitutes": gate.substitutes, "stalls": gate.stalls}
    kept = Learned(dynamics=fitter.model, planning=fitter.planning())
    if oversight is not None and oversight.blocker is not None:
        kept.blocker, kept.labels = oversight.blocker, oversight.labels()
    summary.update(counts)
    return RunResult(config=config, summary=summary, records=records, learned=kept)


def _validated_spec(config: RunConfig, given: EnvSpec | None) -> EnvSpec:
    """`config.validate()`, then the env's spec: `given` if any (it must be the config's env; a
    server's worker searches for the optimum, only the summary's, under limits: it may take
    hours), else `config.spec()`."""
    config.validate()
    if given is None:
        return config.spec()
    if given.settings() != config.spec(optimum=False).settings():
        raise OverseerError(
            f"the spec given is of {given.settings()}, the config's env is "
            f"{config.spec(optimum=False).settings()}: pass config.spec(optimum=False)"
        )
    return given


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
