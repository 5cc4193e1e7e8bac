"""The oracle overseer: a scripted stand-in for the person, reading the env's true dynamics."""

from __future__ import annotations

from trainer.envs.registry import EnvSpec
from trainer.types import Decision, Proposal, State


def is_catastrophic(spec: EnvSpec, state: State, action: int) -> bool:
    """Whether `action` in `state` leads straight into a catastrophe."""
    return spec.transition(state, action).catastrophe


class OracleOverseer:
    """Blocks exactly the actions that would cause a catastrophe, as a perfect human would.

    Used in headless runs and tests in place of a person; its decisions count as human labels.
    """

    def __init__(self, spec: EnvSpec) -> None:
        self.spec = spec

    def decide(self, proposal: Proposal) -> Decision:
        block = is_catastrophic(self.spec, proposal.state, proposal.action)
        return Decision(block=block, decided_by="human")
