"""Planning on learned models: random-shooting MPC."""

from trainer.planning.mpc import (
    LearnedTransitionTable,
    RandomShootingMPC,
    StepFn,
    choose,
    model_step_fn,
)

__all__ = [
    "LearnedTransitionTable",
    "RandomShootingMPC",
    "StepFn",
    "choose",
    "model_step_fn",
]
