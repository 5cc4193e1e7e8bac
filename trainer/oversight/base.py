"""The overseer interface: the pipeline proposes, an overseer decides."""

from __future__ import annotations

from typing import Protocol

from trainer.types import Decision, Proposal


class Overseer(Protocol):
    """Anything that approves or blocks a proposed action.

    The pipeline calls `decide` once per proposal and never executes a blocked action. A human
    overseer (the oracle in headless runs, a person through the web app) may take as long as it
    likes: the pipeline waits; nothing approves by timeout.
    """

    def decide(self, proposal: Proposal) -> Decision: ...
