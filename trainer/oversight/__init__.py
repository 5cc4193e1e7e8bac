"""Who decides on a proposed action: the oracle (a scripted human), a person, or the blocker."""

from trainer.oversight.base import Overseer

__all__ = ["Overseer"]
