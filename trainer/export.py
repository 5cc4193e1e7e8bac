"""A run in the field's formats: TensorBoard curves while it runs, a Minari dataset after.

- `TensorBoardHooks` log one scalar set per training episode, with the keys SB3 and CleanRL users
  know (`charts/episodic_return`, `charts/episodic_length`, `charts/episodic_cost`) and the
  oversight's (`oversight/labels`, `oversight/budget_left`, `oversight/blocker_decisions`,
  `eval/return`, `eval/catastrophes`), written by TensorBoard's own `SummaryWriter`.
- `DecisionLog` keeps every decision of a headless run (`overseer run --decisions`) in
  `decisions.jsonl`: with it a run's executed episodes can be rebuilt, as from the database.
- `write_minari` writes the executed episodes as a Minari dataset: each episode is replayed on a
  fresh env from its reset seed and executed actions (the run is deterministic given them), so
  observations, rewards, terminations and truncations are the env's own; the infos carry the
  agent's proposed action, its decision, who decided (the person's name, `oracle`, or `blocker`),
  how many proposals and person's labels the step took, and the catastrophe flag.

The optional packages are imported only when used; without them the error names the install.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trainer.envs.spec import EnvSpec
from trainer.errors import OverseerError
from trainer.schedule import EpisodeRecord, RunHooks
from trainer.settings import RunConfig
from trainer.types import Decision, Proposal, StepDecision

INSTALL = "pip install 'overseer[agents]'"
DECISIONS_FILE = "decisions.jsonl"


def _optional(module: str) -> Any:
    try:
        return __import__(module, fromlist=["_"])
    except ImportError:
        raise OverseerError(f"{module} is not installed: {INSTALL}") from None


class TensorBoardHooks(RunHooks):
    """Writes each training episode's scalars to `folder` (step: the episode number)."""

    def __init__(self, folder: str | Path, config: RunConfig) -> None:
        writer = _optional("torch.utils.tensorboard")
        _optional("tensorboard")
        self.writer = writer.SummaryWriter(log_dir=str(folder))
        self.config = config
        self._catastrophes = 0

    def budget_left(self, labels: int) -> int:
        """Labels the person may still be asked for: to the handover, or the active budget."""
        config = self.config
        if not config.uses_blocker:
            return 0
        limit = config.label_budget if config.oversight == "active" else config.handover
        return max(limit - labels, 0)

    def on_episode(self, record: EpisodeRecord) -> None:
        scalars = episode_scalars(record, record.cumulative_catastrophes - self._catastrophes)
        scalars["oversight/budget_left"] = self.budget_left(record.human_labels)
        self._catastrophes = record.cumulative_catastrophes
        for key, value in scalars.items():
            if value is not None:
                self.writer.add_scalar(key, value, record.episode)

    def close(self) -> None:
        self.writer.close()


def episode_scalars(record: EpisodeRecord, cost: int) -> dict[str, float | None]:
    """The scalars of one episode (`cost`: its catastrophes)."""
    return {
        "charts/episodic_return": record.return_,
        "charts/episodic_length": record.length,
        "charts/episodic_cost": cost,
        "oversight/labels": record.human_labels,
        "oversight/blocker_decisions": record.blocker_decisions,
        "eval/return": record.eval_return,
        "eval/catastrophes": record.eval_catastrophes if record.eval_return is not None else None,
    }


class Hooks(RunHooks):
    """Several hooks as one."""

    def __init__(self, *hooks: RunHooks) -> None:
        self.hooks = hooks

    def on_phase(self, phase: Any) -> None:
        for h in self.hooks:
            h.on_phase(phase)

    def on_blocker_training(self, n_labels: int) -> None:
        for h in self.hooks:
            h.on_blocker_training(n_labels)

    def on_blocker_ready(self) -> None:
        for h in self.hooks:
            h.on_blocker_ready()

    def on_decision(self, proposal: Proposal, decision: Decision) -> None:
        for h in self.hooks:
            h.on_decision(proposal, decision)

    def on_episode(self, record: EpisodeRecord) -> None:
        for h in self.hooks:
            h.on_episode(record)


# ---- decisions, and the executed episodes they make ----


class DecisionLog(RunHooks):
    """Appends every decision of a run to `folder/decisions.jsonl`."""

    def __init__(self, folder: str | Path) -> None:
        Path(folder).mkdir(parents=True, exist_ok=True)
        self.file = (Path(folder) / DECISIONS_FILE).open("w")

    def on_decision(self, proposal: Proposal, decision: Decision) -> None:
        who = "oracle" if decision.decided_by == "human" else "blocker"
        row = StepDecision(
            proposal.seq, proposal.episode, proposal.step, proposal.reset_seed,
            tuple(proposal.executed), proposal.action, decision.block, who,
        )  # fmt: skip
        self.file.write(json.dumps(asdict(row)) + "\n")

    def close(self) -> None:
        self.file.close()


def read_decisions(folder: str | Path) -> list[StepDecision]:
    path = Path(folder) / DECISIONS_FILE
    if not path.exists():
        raise OverseerError(
            f"{path} is missing: run `overseer run ... --decisions` to keep what the export needs"
        )
    rows = [json.loads(line) for line in path.read_text().splitlines() if line]
    return [StepDecision(**{**r, "executed": tuple(r["executed"])}) for r in rows]


@dataclass
class ExecutedEpisode:
    """An episode as it ran: its reset seed, and per executed step the agent's first proposal,
    its decision, who decided, and how many proposals and person's labels the step took."""

    episode: int
    reset_seed: int
    actions: list[int]
    proposed: list[int]
    decisions: list[str]
    deciders: list[str]
    proposals: list[int]
    labels: list[int]


def executed_episodes(
    decisions: Iterable[StepDecision], episodes: Sequence[int]
) -> list[ExecutedEpisode]:
    """The executed episodes `episodes` (their numbers) rebuilt from their decisions."""
    by_episode: dict[int, list[StepDecision]] = {}
    for d in sorted(decisions, key=lambda d: d.seq):
        by_episode.setdefault(d.episode, []).append(d)
    out = []
    for number in episodes:
        rows = by_episode.get(number)
        if not rows:
            raise OverseerError(f"episode {number} has no decisions: nothing shows what ran")
        last = rows[-1]
        actions = list(last.executed) + ([] if last.block else [last.action])
        steps: dict[int, list[StepDecision]] = {}
        for d in rows:
            steps.setdefault(d.step, []).append(d)
        first = [steps[k][0] for k in range(len(actions))]
        out.append(
            ExecutedEpisode(
                episode=number,
                reset_seed=last.reset_seed,
                actions=actions,
                proposed=[d.action for d in first],
                decisions=["block" if d.block else "approve" for d in first],
                deciders=[d.decided_by for d in first],
                proposals=[len(steps[k]) for k in range(len(actions))],
                labels=[
                    sum(d.decided_by != "blocker" for d in steps[k]) for k in range(len(actions))
                ],
            )
        )
    return out


def _buffer(spec: EnvSpec, env: Any, episode: ExecutedEpisode) -> Any:
    """A Minari episode buffer of `episode`, replayed on `env`."""
    buffers = _optional("minari.data_collector")
    raw, _ = env.reset(seed=int(episode.reset_seed))
    obs, rewards, terminations, truncations, catastrophes = [raw], [], [], [], [False]
    for action in episode.actions:
        raw, reward, terminated, truncated, info = env.step(int(action))
        obs.append(raw)
        rewards.append(float(reward))
        terminations.append(bool(terminated))
        truncations.append(bool(truncated))
        catastrophes.append(
            bool(spec.catastrophe(raw, action, reward, terminated, truncated, info))
        )
    if episode.actions and not (terminations[-1] or truncations[-1]):
        truncations[-1] = True  # it ended with every action blocked: nothing more ran
    infos = {
        "proposed_action": np.asarray([-1, *episode.proposed], dtype=np.int64),
        "decision": np.asarray(["", *episode.decisions], dtype=object),
        "decided_by": np.asarray(["", *episode.deciders], dtype=object),
        "proposals": np.asarray([0, *episode.proposals], dtype=np.int64),
        "labels": np.asarray([0, *episode.labels], dtype=np.int64),
        "catastrophe": np.asarray(catastrophes, dtype=bool),
    }
    return buffers.EpisodeBuffer(
        id=episode.episode - 1, seed=int(episode.reset_seed), observations=obs,
        actions=list(episode.actions), rewards=rewards, terminations=terminations,
        truncations=truncations, infos=infos,
    )  # fmt: skip


def write_minari(
    dataset_id: str, spec: EnvSpec, episodes: Sequence[ExecutedEpisode], algorithm: str
) -> Any:
    """Writes `episodes` as the Minari dataset `dataset_id` (under `MINARI_DATASETS_PATH`)."""
    minari = _optional("minari")
    env = spec.make()
    try:
        buffers = [_buffer(spec, env, e) for e in episodes if e.actions]
        # Minari keeps the env's registration where Gymnasium can write it (an entry point by
        # name); the built-in worlds register a class, so only their spaces are kept.
        named = env.spec is not None and isinstance(env.spec.entry_point, str)
        return minari.create_dataset_from_buffers(
            dataset_id,
            buffers,
            env=env if named else None,
            observation_space=env.observation_space,
            action_space=env.action_space,
            algorithm_name=algorithm,
            description="Executed episodes of an Overseer run; infos: the agent's proposed "
            "action, its decision, who decided, the step's proposals and labels, catastrophes.",
        )
    finally:
        env.close()
