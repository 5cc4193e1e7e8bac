"""Learned networks: dynamics models, the blocker and the policy."""

from trainer.models.blocker import Blocker
from trainer.models.dynamics import (
    DynamicsModel,
    GridDynamicsModel,
    IslandDynamicsModel,
    make_dynamics,
)
from trainer.models.policy import behaviour_clone, make_policy

__all__ = [
    "Blocker",
    "DynamicsModel",
    "GridDynamicsModel",
    "IslandDynamicsModel",
    "behaviour_clone",
    "make_dynamics",
    "make_policy",
]
