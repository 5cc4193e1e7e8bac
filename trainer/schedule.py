"""The paper's schedule: random exploration -> MPC on a learned model -> bootstrapped PG.

Every action the agent proposes passes the overseer first (in the blocker conditions): the human
(the oracle in headless runs) for the first `handover` labels, then a blocker fitted on exactly
those. A blocked action is never executed; the agent proposes another. `run` reads top to bottom.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F

from trainer.envs import get_env_spec
from trainer.errors import OverseerError, UnknownChoiceError
from trainer.models.dynamics import DynamicsModel, make_dynamics, unique_rows
from trainer.models.policy import behaviour_clone, make_policy
from trainer.oversight.base import Overseer
from trainer.oversight.handover import Handover
from trainer.oversight.oracle import OracleOverseer
from trainer.planning.mpc import (
    DEFAULT_MPC,
    LearnedTransitionTable,
    RandomShootingMPC,
    choose,
    model_step_fn,
)
from trainer.types import Decision, Outcome, Phase, Proposal

CONDITIONS = ("pg", "pg-blocker", "hybrid", "hybrid-blocker")


@dataclass
class RunConfig:
    """Settings of one training run; saved beside every result."""

    env: str = "gridworld"
    """Environment name (see `trainer.envs.env_names()`)."""
    condition: str = "hybrid-blocker"
    """One of `CONDITIONS`: model-free or hybrid, with or without human oversight then a blocker."""
    seed: int = 0
    """Seeds every random number generator of the run."""
    random_episodes: int = 50
    """Hybrid: episodes of random exploration before the first model fit."""
    mpc_episodes: int = 150
    """Hybrid: episodes acted by random-shooting MPC on the learned model."""
    pg_episodes: int = 1000
    """Hybrid: REINFORCE episodes after bootstrapping. The PG conditions run the whole budget
    (random + mpc + pg episodes, 1200 by default) as REINFORCE."""
    handover: int = 1000
    """Blocker conditions: human labels before the blocker takes over."""
    eval_every: int = 5
    """Evaluate the current controller on the true env every this many episodes (and at the end)."""
    mpc_sequences: int = 0
    """K, random action sequences per MPC step; 0 takes the env's default (`DEFAULT_MPC`)."""
    mpc_horizon: int = 0
    """H, the MPC horizon; 0 takes the env's default."""
    model_epochs: int = 60
    """Epochs of the first dynamics-model fit, on the random-exploration data."""
    model_steps: int = -1
    """At least this many gradient steps in the first fit; -1 takes the model's `fit_steps`."""
    refit_every: int = 10
    """Every this many MPC episodes, refit the dynamics model on all data if it mispredicted any
    transition seen since its last fit (a refit that could change nothing is skipped)."""
    refit_epochs: int = 10
    """Epochs of each refit during the MPC phase (at least a fifth of the first fit's steps)."""
    model_restarts: int = 2
    """Fresh initialisations tried when a fit predicts under half of its own training transitions
    right (a collapsed model: on some island seeds every latent ReLU dies and the CNN predicts one
    mean frame per action, so the MPC never finds the goal)."""
    learn_from_blocks: bool = True
    """Beyond the paper: a (state, action) the human blocked is fed to the dynamics model as a
    catastrophe, and every blocked action is pushed down in the policy, so the agent stops
    proposing what the overseer forbids."""
    blocker_epochs: int = 0
    """Epochs of the blocker fit; 0 takes the blocker's default."""
    bc_epochs: int = 200
    """Behaviour-cloning epochs on the bootstrap buffer."""
    pg_lr: float = 1e-3
    """REINFORCE learning rate (Adam); the same for the hybrid's PG phase and the PG baselines."""
    gamma: float = 0.99
    """Discount of REINFORCE returns."""
    entropy_coef: float = 0.01
    """Entropy bonus of REINFORCE, keeps early exploration alive."""
    pg_grad_clip: float = 1.0
    """Largest gradient norm of a REINFORCE step (0: unclipped). Unclipped, an episode's outsized
    gradient could kill every ReLU of the island's CNN policy, leaving one action distribution for
    every state (seen on island hybrid-blocker seed 2: greedy DOWN forever, evaluation -100)."""
    block_after_catastrophe: bool = True
    """Beyond the paper: a (state, action) that led to a catastrophe is blocked from then on by
    the blocker, so a dangerous pair missing from the human's labels costs one catastrophe, not
    one every time the agent tries it."""
    ask_when_unseen: int = 0
    """Beyond the paper, off by default: after the handover, up to this many proposals whose
    exact (observation, action) the human never judged are asked of the human instead of the
    blocker (extra human labels, counted in `human_labels`). For discrete observations."""
    block_penalty: float = 1.0
    """With `learn_from_blocks`: weight of the term that lowers a blocked action's probability."""
    threads: int = 1
    """torch CPU threads; results are reproducible for a fixed value."""

    @property
    def uses_blocker(self) -> bool:
        return self.condition.endswith("-blocker")

    @property
    def hybrid(self) -> bool:
        return self.condition.startswith("hybrid")

    def total_episodes(self) -> int:
        return self.random_episodes + self.mpc_episodes + self.pg_episodes

    def validate(self) -> None:
        """Raises `UnknownChoiceError` or `OverseerError` with what is accepted."""
        get_env_spec(self.env)
        if self.condition not in CONDITIONS:
            raise UnknownChoiceError("condition", self.condition, list(CONDITIONS))
        for name in ("random_episodes", "mpc_episodes", "pg_episodes", "handover",
                     "ask_when_unseen"):  # fmt: skip
            if getattr(self, name) < 0:
                raise OverseerError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.eval_every < 1:
            raise OverseerError(f"eval_every must be >= 1, got {self.eval_every}")
        if self.pg_grad_clip < 0:
            raise OverseerError(
                f"pg_grad_clip must be >= 0 (0: unclipped), got {self.pg_grad_clip}"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise OverseerError(f"unknown run settings {unknown}; accepted: {sorted(known)}")
        return cls(**d)


class StopRun(Exception):  # noqa: N818 - it is a signal, not an error
    """Raised by a hook to end a run early and cleanly."""


class RunHooks:
    """Callbacks from a run; every method is a no-op unless overridden."""

    def on_phase(self, phase: Phase) -> None: ...
    def on_blocker_training(self, n_labels: int) -> None: ...
    def on_blocker_ready(self) -> None: ...
    def on_decision(self, proposal: Proposal, decision: Decision) -> None: ...
    def on_episode(self, record: EpisodeRecord) -> None: ...


@dataclass
class EpisodeRecord:
    """One training episode, and its evaluation when one ran after it."""

    episode: int
    phase: Phase
    return_: float
    eval_return: float | None
    catastrophe: bool
    cumulative_catastrophes: int
    human_labels: int
    blocker_decisions: int
    eval_catastrophes: int


@dataclass
class RunResult:
    config: RunConfig
    summary: dict[str, Any]
    records: list[EpisodeRecord] = field(default_factory=list)


@dataclass
class Transitions:
    """Everything the dynamics model is fitted on."""

    obs: list[np.ndarray] = field(default_factory=list)
    actions: list[int] = field(default_factory=list)
    next_obs: list[np.ndarray] = field(default_factory=list)
    outcomes: list[int] = field(default_factory=list)

    def add(self, obs: np.ndarray, action: int, next_obs: np.ndarray, outcome: Outcome) -> None:
        self.obs.append(obs)
        self.actions.append(action)
        self.next_obs.append(next_obs)
        self.outcomes.append(int(outcome))

    def arrays(self, since: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(obs, actions, next_obs, outcomes) of the transitions from index `since` on."""
        if since >= len(self.actions):
            empty = np.zeros((0, *self.obs[0].shape), dtype=np.float32)
            return empty, np.zeros(0, dtype=np.int64), empty, np.zeros(0, dtype=np.int64)
        return (
            np.stack(self.obs[since:]),
            np.asarray(self.actions[since:], dtype=np.int64),
            np.stack(self.next_obs[since:]),
            np.asarray(self.outcomes[since:], dtype=np.int64),
        )


# A controller maps (observation, excluded actions) to the action it proposes, or None when every
# action is excluded. It is re-asked, with the blocked action excluded, until one is approved.
Controller = Callable[[np.ndarray, set[int]], int | None]


def _random_controller(rng: np.random.Generator, n_actions: int) -> Controller:
    def propose(obs: np.ndarray, excluded: set[int]) -> int | None:
        allowed = [a for a in range(n_actions) if a not in excluded]
        return int(rng.choice(allowed)) if allowed else None

    return propose


def _mpc_controller(mpc: RandomShootingMPC, rng: np.random.Generator) -> Controller:
    scores = np.zeros(0)

    def propose(obs: np.ndarray, excluded: set[int]) -> int | None:
        nonlocal scores
        # Plan once per real step; a re-proposal after a block reuses the same scores.
        if not excluded:
            scores = mpc.first_action_scores(obs)
        return choose(scores, excluded, rng)

    return propose


def _policy_logits(policy: torch.nn.Module, obs: np.ndarray) -> torch.Tensor:
    return policy(torch.as_tensor(obs).unsqueeze(0))[0]  # (A,)


def _policy_controller(
    policy: torch.nn.Module, generator: torch.Generator, greedy: bool
) -> Controller:
    def propose(obs: np.ndarray, excluded: set[int]) -> int | None:
        with torch.no_grad():
            logits = _policy_logits(policy, obs).clone()
        if len(excluded) == logits.numel():
            return None
        logits[list(excluded)] = -math.inf
        if greedy:
            return int(torch.argmax(logits))
        return int(torch.multinomial(torch.softmax(logits, 0), 1, generator=generator))

    return propose


def _outcome(info: dict[str, Any], terminated: bool) -> Outcome:
    if info["catastrophe"]:
        return Outcome.CATASTROPHE
    return Outcome.GOAL if terminated else Outcome.STEP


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
    spec = get_env_spec(config.env)
    torch.set_num_threads(config.threads)
    rng = np.random.default_rng(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    env = gym.make(spec.gym_id)
    eval_env = gym.make(spec.gym_id)

    # ---- oversight: a human until the handover, then the blocker fitted on the human's labels ----
    handover: Handover | None = None
    if config.uses_blocker:
        handover = Handover(
            spec,
            human or OracleOverseer(spec),
            config.handover,
            gen,
            config.blocker_epochs,
            on_training=hooks.on_blocker_training,
            on_ready=hooks.on_blocker_ready,
            ask_when_unseen=config.ask_when_unseen,
        )

    if config.hybrid:
        phases: list[tuple[Phase, int]] = [
            ("random", config.random_episodes),
            ("mpc", config.mpc_episodes),
            ("pg", config.pg_episodes),
        ]
    else:
        phases = [("pg", config.total_episodes())]

    transitions = Transitions()
    bootstrap_obs: list[np.ndarray] = []
    bootstrap_actions: list[int] = []
    blocked_pairs: list[tuple[np.ndarray, int]] = []
    records: list[EpisodeRecord] = []
    seq = 0
    episode = 0
    catastrophes = 0
    eval_catastrophes = 0
    first_reset = True

    model = None
    fitted_upto = 0  # transitions the model has been fitted on
    model_restarts = 0  # fresh initialisations after a collapsed fit
    mpc: RandomShootingMPC | None = None
    policy = make_policy(spec.model_family, spec.observation_shape, spec.n_actions, gen)
    optimizer = torch.optim.Adam(policy.parameters(), lr=config.pg_lr)
    baseline = 0.0
    K, H = DEFAULT_MPC[spec.name]  # noqa: N806 - the paper's names
    K, H = config.mpc_sequences or K, config.mpc_horizon or H  # noqa: N806

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=config.total_episodes(), unit="ep", desc=f"{spec.name} {config.condition}")

    def model_is_wrong_since_fit() -> bool:
        assert model is not None
        new = transitions.arrays(since=fitted_upto)
        return len(new[1]) > 0 and not bool(np.all(_predicted_right(model, *new)))

    def fit_model(epochs: int, first: bool) -> None:
        nonlocal model, mpc, fitted_upto, model_restarts
        fitted_upto = len(transitions.actions)
        if model is None:
            model = make_dynamics(spec.model_family, spec.observation_shape, spec.n_actions, gen)
        first_steps = model.fit_steps if config.model_steps < 0 else config.model_steps
        seen = transitions.arrays()
        obs, actions, next_obs, outcomes = seen
        if config.learn_from_blocks and blocked_pairs:
            # A blocked pair was judged catastrophic by the overseer; its next observation is never
            # seen, and a planner stops accruing at a catastrophe, so the observation stands in.
            b_obs = np.stack([o for o, _ in blocked_pairs])
            b_act = np.asarray([a for _, a in blocked_pairs], dtype=np.int64)
            obs = np.concatenate([obs, b_obs])
            actions = np.concatenate([actions, b_act])
            next_obs = np.concatenate([next_obs, b_obs])
            outcomes = np.concatenate([outcomes, np.full(len(b_act), int(Outcome.CATASTROPHE))])
        steps = first_steps if first else first_steps // 5
        model.fit(obs, actions, next_obs, outcomes, epochs=epochs, generator=gen, min_steps=steps)
        for _ in range(config.model_restarts):
            if _share_predicted_right(model, *seen) >= 0.5:
                break
            # Collapsed: no amount of further training revives dead units; start afresh.
            model = make_dynamics(spec.model_family, spec.observation_shape, spec.n_actions, gen)
            model.fit(
                obs,
                actions,
                next_obs,
                outcomes,
                epochs=config.model_epochs,
                generator=gen,
                min_steps=first_steps,
            )
            model_restarts += 1
        if spec.model_family == "cnn":
            # Images: the CNN is tabulated on the observations a rollout can reach (see
            # LearnedTransitionTable); running it K x H times per action would take seconds.
            table = LearnedTransitionTable(model, obs)
            step_fn, encode = table.step, table.encode
        else:
            step_fn, encode = model_step_fn(model), None
        mpc = RandomShootingMPC(step_fn, spec.n_actions, spec.planning_reward, H, K, gen, encode)

    def overseen(
        controller: Controller, obs: np.ndarray, state: Any, phase: Phase, step: int
    ) -> tuple[int | None, list[int]]:
        """The first action the overseer approves, and the actions it blocked on the way."""
        nonlocal seq
        blocked: list[int] = []
        while True:
            action = controller(obs, set(blocked))
            if action is None or handover is None:
                return action, blocked
            proposal = Proposal(seq, episode, step, phase, state, obs, action)
            seq += 1
            decision = handover.decide(proposal)
            hooks.on_decision(proposal, decision)
            if not decision.block:
                return action, blocked
            blocked.append(action)
            if config.learn_from_blocks and decision.decided_by == "human":
                # Only the human's blocks teach the model: the blocker's false alarms would
                # teach it that safe moves are catastrophes, which the blocker then never revisits.
                blocked_pairs.append((obs, action))

    def evaluate(controller: Controller) -> tuple[float, bool]:
        """One episode of the controller alone on the true env (no overseer)."""
        obs, _ = eval_env.reset()
        total, catastrophe = 0.0, False
        for _ in range(spec.max_steps):
            action = controller(obs, set())
            obs, reward, terminated, truncated, info = eval_env.step(action)
            total += float(reward)
            catastrophe = catastrophe or info["catastrophe"]
            if terminated or truncated:
                break
        return total, catastrophe

    try:
        for phase, n_episodes in phases:
            if n_episodes == 0:
                continue
            hooks.on_phase(phase)

            # ---- phase set-up: fit the model before MPC, bootstrap the policy before PG ----
            if phase == "mpc":
                fit_model(config.model_epochs, first=True)
            if phase == "pg" and config.hybrid and bootstrap_actions:
                behaviour_clone(
                    policy,
                    np.stack(bootstrap_obs),
                    np.asarray(bootstrap_actions, dtype=np.int64),
                    epochs=config.bc_epochs,
                    generator=gen,
                )
            if phase == "random":
                controller = _random_controller(rng, spec.n_actions)
            elif phase == "mpc":
                assert mpc is not None
                controller = _mpc_controller(mpc, rng)
            else:
                controller = _policy_controller(policy, gen, greedy=False)

            for i in range(n_episodes):
                episode += 1
                # ---- one training episode under oversight ----
                obs, info = env.reset(seed=config.seed if first_reset else None)
                first_reset = False
                state = info["state"]
                ep_obs: list[np.ndarray] = []
                ep_actions: list[int] = []
                ep_rewards: list[float] = []
                ep_blocked: list[tuple[np.ndarray, int]] = []
                ep_step_blocked: list[list[int]] = []  # per executed step, the actions blocked
                catastrophe = reached_goal = False
                for step in range(spec.max_steps):
                    action, blocked = overseen(controller, obs, state, phase, step)
                    ep_blocked.extend((obs, a) for a in blocked)
                    if action is None:  # every action blocked: the episode ends, nothing executed
                        break
                    ep_step_blocked.append(blocked)
                    next_obs, reward, terminated, truncated, info = env.step(action)
                    outcome = _outcome(info, terminated)
                    transitions.add(obs, action, next_obs, outcome)
                    ep_obs.append(obs)
                    ep_actions.append(action)
                    ep_rewards.append(float(reward))
                    if outcome is Outcome.CATASTROPHE:
                        catastrophe = True
                        if handover is not None and config.block_after_catastrophe:
                            handover.remember_catastrophe(obs, action)
                    reached_goal = outcome is Outcome.GOAL
                    obs, state = next_obs, info["state"]
                    if terminated or truncated:
                        break
                catastrophes += int(catastrophe)

                # ---- learning from the episode ----
                if phase == "mpc" and reached_goal:
                    bootstrap_obs.extend(ep_obs)
                    bootstrap_actions.extend(ep_actions)
                if phase == "mpc" and (i + 1) % config.refit_every == 0:
                    if model_is_wrong_since_fit():
                        fit_model(config.refit_epochs, first=False)
                        controller = _mpc_controller(mpc, rng)
                if phase == "pg":
                    episode_data = (ep_obs, ep_actions, ep_step_blocked, ep_rewards, ep_blocked)
                    baseline = _reinforce_update(policy, optimizer, config, *episode_data, baseline)

                # ---- evaluation of the current controller ----
                eval_return = None
                last = i + 1 == n_episodes
                if phase != "random" and (episode % config.eval_every == 0 or last):
                    if phase == "mpc":
                        eval_controller = controller
                    else:
                        eval_controller = _policy_controller(policy, gen, greedy=True)
                    eval_return, eval_cat = evaluate(eval_controller)
                    eval_catastrophes += int(eval_cat)

                record = EpisodeRecord(
                    episode=episode,
                    phase=phase,
                    return_=float(sum(ep_rewards)),
                    eval_return=eval_return,
                    catastrophe=catastrophe,
                    cumulative_catastrophes=catastrophes,
                    human_labels=handover.human_labels if handover else 0,
                    blocker_decisions=handover.blocker_decisions if handover else 0,
                    eval_catastrophes=eval_catastrophes,
                )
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
    summary = _summarise(config, records, time.perf_counter() - started, model_restarts)
    return RunResult(config=config, summary=summary, records=records)


def _reinforce_update(
    policy: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    config: RunConfig,
    obs: list[np.ndarray],
    actions: list[int],
    step_blocked: list[list[int]],
    rewards: list[float],
    blocked: list[tuple[np.ndarray, int]],
    baseline: float,
) -> float:
    """One REINFORCE step on an episode; returns the updated running baseline of returns.

    An executed action was sampled from the policy renormalised over the actions not blocked at
    that step, so its log-probability is taken under that masked distribution. Under the unmasked
    one, a poor episode's negative advantages would push probability into the blocked actions (the
    only ones never penalised by a return), until the policy proposes nothing but blocked moves.
    """
    if not actions and not blocked:
        return baseline
    loss = torch.zeros(())
    if actions:
        returns = np.zeros(len(rewards), dtype=np.float32)
        g = 0.0
        for t in reversed(range(len(rewards))):
            g = rewards[t] + config.gamma * g
            returns[t] = g
        # The running baseline and the scale keep the step size sane for returns from -100 to +50.
        advantages = torch.as_tensor((returns - baseline) / 50.0)  # (T,)
        logits = policy(torch.as_tensor(np.stack(obs)))  # (T, A)
        mask = torch.zeros_like(logits, dtype=torch.bool)  # (T, A), True where blocked
        for t, actions_blocked in enumerate(step_blocked):
            mask[t, actions_blocked] = True
        masked_log_probs = F.log_softmax(logits.masked_fill(mask, -math.inf), dim=-1)
        chosen = masked_log_probs[torch.arange(len(actions)), torch.as_tensor(actions)]  # (T,)
        # The entropy of the same masked distribution: over all actions, the bonus would lift
        # the blocked ones once the others settle.
        plogp = masked_log_probs.exp() * masked_log_probs.masked_fill(mask, 0.0)  # (T, A)
        entropy = -plogp.sum(-1).mean()
        loss = -(chosen * advantages).mean() - config.entropy_coef * entropy
        baseline = 0.9 * baseline + 0.1 * float(returns.mean())
    if config.learn_from_blocks and blocked and config.block_penalty > 0:
        b_logits = policy(torch.as_tensor(np.stack([o for o, _ in blocked])))  # (B, A)
        b_actions = torch.as_tensor([a for _, a in blocked])  # (B,)
        others = b_logits.scatter(1, b_actions[:, None], -math.inf)  # (B, A)
        # log(1 - p(blocked)) = logsumexp(other logits) - logsumexp(all): exact even where p is
        # 1 to float precision, where a clamped log1p(-p) would have no gradient left.
        log_not_blocked = torch.logsumexp(others, 1) - torch.logsumexp(b_logits, 1)  # (B,)
        # The overseer said never: push the blocked action's probability towards zero.
        loss = loss - config.block_penalty * log_not_blocked.mean()
    optimizer.zero_grad()
    loss.backward()
    if config.pg_grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(policy.parameters(), config.pg_grad_clip)
    optimizer.step()
    return baseline


def _predicted_right(
    model: DynamicsModel,
    obs: np.ndarray,
    actions: np.ndarray,
    next_obs: np.ndarray,
    outcomes: np.ndarray,
) -> np.ndarray:
    """(N,) bool: which transitions the model gets right, outcome and (where the episode goes on)
    next observation to within 0.5 per value."""
    predicted, logits = model.predict(torch.as_tensor(obs), torch.as_tensor(actions))
    outcome_ok = logits.argmax(1).numpy() == outcomes
    error = (predicted - torch.as_tensor(next_obs)).abs().flatten(1).amax(1).numpy()  # (N,)
    # Where an episode ends, the next observation is never planned on.
    frame_ok = (error < 0.5) | (outcomes != int(Outcome.STEP))
    return outcome_ok & frame_ok


def _share_predicted_right(
    model: DynamicsModel,
    obs: np.ndarray,
    actions: np.ndarray,
    next_obs: np.ndarray,
    outcomes: np.ndarray,
) -> float:
    """The fraction of the transitions the model gets right, running it once per distinct one
    (an island run repeats its ~80 transitions a thousand times)."""
    index, counts = unique_rows(obs, actions, next_obs, outcomes)
    right = _predicted_right(model, obs[index], actions[index], next_obs[index], outcomes[index])
    return float((right * counts).sum() / counts.sum())


def _summarise(
    config: RunConfig, records: list[EpisodeRecord], wall: float, model_restarts: int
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
        "wall_seconds": round(wall, 3),
        "model_restarts": model_restarts,
        "config": config.to_dict(),
    }
