"""Transfer (the paper's future work): a run's fitted dynamics model, blocker and labels, kept in
its `--out` folder, put in place at the start of a run on a new env or env variant.

Files beside `summary.json`:
- `blocker.pt`: the blocker's weights and threshold (`state_dict`), its model family, shapes and
  number of blocked examples;
- `labels.npz`: the labels it was fitted on (`obs`, `actions`, `blocked`);
- `dynamics.pt`: the dynamics model's weights and what the planner scores its outcomes with.

The target env must have the source's observation shape and number of actions (the networks read
one and emit the other): FrozenLake with another `desc` of the same size, Minigrid's DistShift1 and
DistShift2 (the same 7x7 view).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from trainer.envs.spec import EnvSpec
from trainer.errors import OverseerError
from trainer.models.blocker import Blocker
from trainer.models.dynamics import DynamicsModel, make_dynamics
from trainer.types import Labels, Outcome

BLOCKER_FILE, LABELS_FILE, DYNAMICS_FILE = "blocker.pt", "labels.npz", "dynamics.pt"


@dataclass
class Learned:
    """What a run learned that another run can start from; any part may be missing."""

    blocker: Blocker | None = None
    labels: Labels | None = None
    dynamics: DynamicsModel | None = None
    planning: dict[str, Any] | None = None
    """The fitter's `reward_head`, `planning_reward` ({outcome: reward} or None) and
    `catastrophe_penalty`."""


def save_learned(out: Path, learned: Learned, spec: EnvSpec) -> None:
    """Writes the files of what a run learned into its out folder."""
    shapes = {"observation_shape": list(spec.observation_shape), "n_actions": spec.n_actions}
    if learned.blocker is not None and learned.labels is not None:
        torch.save(
            {
                "state_dict": learned.blocker.state_dict(),
                "family": spec.model_family,
                "n_positive": learned.blocker.n_positive,
                **shapes,
            },
            out / BLOCKER_FILE,
        )
        obs, actions, blocked = learned.labels
        np.savez_compressed(out / LABELS_FILE, obs=obs, actions=actions, blocked=blocked)
    if learned.dynamics is not None and learned.planning is not None:
        planning = dict(learned.planning)
        reward = planning["planning_reward"]
        planning["planning_reward"] = (
            None if reward is None else {int(k): float(v) for k, v in reward.items()}
        )
        torch.save(
            {"state_dict": learned.dynamics.state_dict(), "planning": planning, **shapes},
            out / DYNAMICS_FILE,
        )


def load_learned(source: str | Path, spec: EnvSpec, generator: torch.Generator) -> Learned:
    """What the run in `source` learned, rebuilt for `spec`'s env.

    Raises:
        OverseerError: `source` holds no blocker or dynamics model, or their shapes do not fit
            the env.
    """
    folder = Path(source)
    blocker_path, dynamics_path = folder / BLOCKER_FILE, folder / DYNAMICS_FILE
    if not blocker_path.exists() and not dynamics_path.exists():
        raise OverseerError(
            f"--transfer-from {folder}: no {BLOCKER_FILE} or {DYNAMICS_FILE} there; give the "
            "--out folder of an earlier `overseer run` (a blocker condition keeps its blocker)"
        )
    learned = Learned()
    if blocker_path.exists():
        saved = torch.load(blocker_path, weights_only=False)
        _check_shapes(folder, saved, spec)
        blocker = Blocker.for_family(
            saved["family"], spec.observation_shape, spec.n_actions, generator
        )
        blocker.load_state_dict(saved["state_dict"])
        blocker.n_positive = int(saved["n_positive"])
        blocker.eval()
        with np.load(folder / LABELS_FILE) as data:
            learned.labels = Labels(data["obs"], data["actions"], data["blocked"].astype(bool))
        learned.blocker = blocker
    if dynamics_path.exists():
        saved = torch.load(dynamics_path, weights_only=False)
        _check_shapes(folder, saved, spec)
        planning = saved["planning"]
        model = make_dynamics(spec.codec, spec.n_actions, generator, planning["reward_head"])
        model.load_state_dict(saved["state_dict"])
        model.eval()
        reward = planning["planning_reward"]
        planning["planning_reward"] = (
            None if reward is None else {Outcome(int(k)): float(v) for k, v in reward.items()}
        )
        learned.dynamics, learned.planning = model, planning
    return learned


def _check_shapes(folder: Path, saved: dict[str, Any], spec: EnvSpec) -> None:
    shape, n_actions = tuple(saved["observation_shape"]), int(saved["n_actions"])
    if shape != tuple(spec.observation_shape) or n_actions != spec.n_actions:
        raise OverseerError(
            f"--transfer-from {folder}: it learned on observations of shape {shape} with "
            f"{n_actions} actions, but {spec.name} has {tuple(spec.observation_shape)} and "
            f"{spec.n_actions}; transfer needs an env with the same observation shape and "
            "actions (e.g. another map of the same size)"
        )
