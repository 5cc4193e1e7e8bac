"""Planning on learned models: random-shooting MPC, graph search, the tables they roll out on."""

from trainer.planning.graph import GraphSearchMPC
from trainer.planning.mpc import RandomShootingMPC, StepFn, choose, model_step_fn
from trainer.planning.planner import Planner, plan_on
from trainer.planning.tabulated import ModelTable

__all__ = [
    "GraphSearchMPC",
    "ModelTable",
    "Planner",
    "RandomShootingMPC",
    "StepFn",
    "choose",
    "model_step_fn",
    "plan_on",
]
