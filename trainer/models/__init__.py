"""Learned networks: dynamics models, the blocker and the policy."""

from trainer.models.blocker import Blocker
from trainer.models.dynamics import (
    DynamicsModel,
    ImageDynamicsModel,
    OneHotDynamicsModel,
    make_dynamics,
)
from trainer.models.policy import behaviour_clone, make_policy

__all__ = [
    "Blocker",
    "DynamicsModel",
    "OneHotDynamicsModel",
    "ImageDynamicsModel",
    "behaviour_clone",
    "make_dynamics",
    "make_policy",
]
