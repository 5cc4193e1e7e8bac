"""Planning on learned models: random-shooting MPC."""

from trainer.planning.mpc import (
    DEFAULT_MPC,
    LearnedTransitionTable,
    RandomShootingMPC,
    ShootingBudget,
    StepFn,
    choose,
    model_step_fn,
)

__all__ = [
    "DEFAULT_MPC",
    "LearnedTransitionTable",
    "RandomShootingMPC",
    "ShootingBudget",
    "StepFn",
    "choose",
    "model_step_fn",
]
