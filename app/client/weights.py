"""A fitted blocker as bytes: what a worker stores and an `OverseenEnv` loads to decide locally."""

from __future__ import annotations

import io

import torch

from trainer.envs.spec import EnvSpec
from trainer.models.blocker import Blocker


def encode_blocker(blocker: Blocker) -> bytes:
    """`torch.save` of the blocker's weights (the threshold among them) and `n_positive`."""
    buffer = io.BytesIO()
    torch.save({"state_dict": blocker.state_dict(), "n_positive": blocker.n_positive}, buffer)
    return buffer.getvalue()


def decode_blocker(spec: EnvSpec, weights: bytes) -> Blocker:
    """A blocker of the env's family with the weights `encode_blocker` made."""
    saved = torch.load(io.BytesIO(weights), weights_only=True)
    blocker = Blocker.for_family(
        spec.model_family, spec.observation_shape, spec.n_actions, torch.Generator()
    )
    blocker.load_state_dict(saved["state_dict"])
    blocker.n_positive = int(saved["n_positive"])
    blocker.eval()
    return blocker
