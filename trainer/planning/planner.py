"""Which planner a fitted model gets: one per kind of observation, chosen from the spec's codec."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from trainer.models.fitting import ModelFitter
from trainer.planning.graph import GraphSearchMPC
from trainer.planning.mpc import RandomShootingMPC, model_step_fn
from trainer.planning.tabulated import ModelTable


class Planner(Protocol):
    """Scores every first action in a real observation (higher is better)."""

    def first_action_scores(self, obs: np.ndarray) -> np.ndarray: ...

    def forbid(self, obs: np.ndarray, action: int) -> None:
        """A move the overseer blocked: planned as a catastrophe from now on."""
        ...


def plan_on(fitter: ModelFitter) -> RandomShootingMPC | GraphSearchMPC:
    """The MPC on the fitter's last fitted model, with the fitter's budget and planning reward."""
    assert fitter.model is not None and fitter.fitted_obs is not None, "fit the model first"
    spec, model = fitter.spec, fitter.model
    k, h = fitter.budget
    if spec.codec.image:
        # Images: the CNN is tabulated on the observations a rollout can reach (see
        # ModelTable.snapping); running it K x H times per action would take seconds.
        table = ModelTable.snapping(model, fitter.fitted_obs)
        step_fn, encode = table.step, table.encode
    elif spec.planning_reward is None and spec.codec.all_onehot:
        # One-hot observations (Discrete states, Minigrid views): every sequence enumerated
        # on the model memoised per distinct (observation, action); see GraphSearchMPC.
        memo = ModelTable.exact(model, fitter.planning_reward, fitter.catastrophe_penalty)
        return GraphSearchMPC(memo, h)
    else:
        table, step_fn, encode = None, model_step_fn(model), None
    return RandomShootingMPC(
        step_fn,
        spec.n_actions,
        fitter.planning_reward,
        h,
        k,
        fitter.generator,
        encode,
        catastrophe_penalty=fitter.catastrophe_penalty,
        table=table,
    )
