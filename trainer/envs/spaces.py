"""Observation codecs: any Gymnasium observation space -> the float32 arrays the models take.

The models are built from the codec, never from the env's name (as Stable-Baselines3 picks its
features extractor from the space): a bare image `Box` (H, W, C) becomes a (C, H, W) image in [0, 1]
for the paper's convolutional family; everything else becomes one flat vector for an MLP, made of
segments the dynamics model knows how to predict:
- `Discrete(n)` and each entry of `MultiDiscrete`: a one-hot segment (predicted as a categorical);
- `Box` vectors (and images inside a `Dict`), `MultiBinary`: a real segment, scaled to [0, 1] by the
  space's bounds where both are finite (predicted by regression);
- `Dict` / `Tuple`: their parts' segments in order; non-numeric parts (Minigrid's mission `Text`)
  are dropped.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from gymnasium import spaces

from trainer.errors import EnvRefusedError

SegmentKind = Literal["onehot", "real"]


@dataclass(frozen=True)
class Segment:
    """A stretch of a flat observation vector: `size` values, one-hot or real."""

    kind: SegmentKind
    size: int


@dataclass(frozen=True)
class ObservationCodec:
    """Turns an env's raw observation into the float32 array the agent's networks read."""

    shape: tuple[int, ...]
    """Shape of `encode`'s output: (D,) for a vector, (C, H, W) for an image."""
    image: bool
    """Whether the observation is an image (the convolutional family) rather than a vector."""
    segments: tuple[Segment, ...]
    """For a vector, its segments in order (they add up to D); empty for an image."""
    encode: Callable[[Any], np.ndarray]

    @property
    def family(self) -> Literal["mlp", "cnn"]:
        return "cnn" if self.image else "mlp"

    @property
    def all_onehot(self) -> bool:
        return bool(self.segments) and all(s.kind == "onehot" for s in self.segments)


def _is_image(space: spaces.Space) -> bool:
    """A 3-D `Box` with a channel axis of 1, 3 or 4 at either end (Atari, `rgb_array` frames)."""
    if not isinstance(space, spaces.Box) or len(space.shape) != 3:
        return False
    return space.shape[-1] in (1, 3, 4) or space.shape[0] in (1, 3, 4)


def _scale(space: spaces.Box) -> tuple[np.ndarray, np.ndarray] | None:
    """(low, 1 / range) when every bound is finite and not already [0, 1]; None: use as is."""
    low = np.asarray(space.low, dtype=np.float64)
    high = np.asarray(space.high, dtype=np.float64)
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        return None
    if np.all(low == 0.0) and np.all(high == 1.0):
        return None
    span = np.where(high > low, high - low, 1.0)
    return low.astype(np.float32), (1.0 / span).astype(np.float32)


def _box_encoder(space: spaces.Box) -> Callable[[Any], np.ndarray]:
    scale = _scale(space)
    if scale is None:
        return lambda x: np.asarray(x, dtype=np.float32).reshape(-1)
    low, inv = scale[0].reshape(-1), scale[1].reshape(-1)
    return lambda x: (np.asarray(x, dtype=np.float32).reshape(-1) - low) * inv


def _onehot_encoder(n: int, start: int) -> Callable[[Any], np.ndarray]:
    def encode(x: Any) -> np.ndarray:
        out = np.zeros(n, dtype=np.float32)
        out[int(x) - start] = 1.0
        return out

    return encode


def _vector_parts(
    space: spaces.Space,
) -> list[tuple[list[Segment], Callable[[Any], np.ndarray]]]:
    """Segments and an encoder for each numeric part of `space`, in order."""
    if isinstance(space, spaces.Discrete):
        return [
            ([Segment("onehot", int(space.n))], _onehot_encoder(int(space.n), int(space.start)))
        ]
    if isinstance(space, spaces.MultiDiscrete):
        sizes = [int(n) for n in np.asarray(space.nvec).reshape(-1)]
        starts = (
            np.asarray(space.start).reshape(-1) if space.start is not None else [0] * len(sizes)
        )
        offsets = np.cumsum([0, *sizes])

        def encode_multi(x: Any) -> np.ndarray:
            out = np.zeros(offsets[-1], dtype=np.float32)
            flat = np.asarray(x).reshape(-1) - np.asarray(starts)
            out[offsets[:-1] + flat] = 1.0
            return out

        return [([Segment("onehot", n) for n in sizes], encode_multi)]
    if isinstance(space, spaces.MultiBinary):
        size = int(np.prod(space.shape))
        return [([Segment("real", size)], lambda x: np.asarray(x, dtype=np.float32).reshape(-1))]
    if isinstance(space, spaces.Box):
        return [([Segment("real", int(np.prod(space.shape)))], _box_encoder(space))]
    if isinstance(space, spaces.Dict):
        parts = []
        for key, sub in space.spaces.items():
            for segments, enc in _vector_parts(sub):
                parts.append((segments, lambda x, enc=enc, key=key: enc(x[key])))
        return parts
    if isinstance(space, spaces.Tuple):
        parts = []
        for i, sub in enumerate(space.spaces):
            for segments, enc in _vector_parts(sub):
                parts.append((segments, lambda x, enc=enc, i=i: enc(x[i])))
        return parts
    # Text, Graph, Sequence...: not numbers a network can read; dropped.
    return []


def vector_codec(
    parts: list[tuple[list[Segment], Callable[[Any], np.ndarray]]],
) -> ObservationCodec:
    """A flat-vector codec that concatenates the encoded parts."""
    segments = tuple(s for segs, _ in parts for s in segs)
    encoders = [enc for _, enc in parts]
    size = sum(s.size for s in segments)
    if len(encoders) == 1:
        (only,) = encoders
        return ObservationCodec((size,), False, segments, only)
    return ObservationCodec(
        (size,), False, segments, lambda x: np.concatenate([enc(x) for enc in encoders])
    )


def image_codec(space: spaces.Box) -> ObservationCodec:
    """A (C, H, W) float32 image in [0, 1] from an (H, W, C) or (C, H, W) image `Box`."""
    channels_last = space.shape[-1] in (1, 3, 4)
    h, w, c = space.shape if channels_last else (space.shape[1], space.shape[2], space.shape[0])
    scale = _scale(space)

    def encode(x: Any) -> np.ndarray:
        image = np.asarray(x, dtype=np.float32)
        if scale is not None:
            image = (image - scale[0]) * scale[1]
        return np.ascontiguousarray(image.transpose(2, 0, 1)) if channels_last else image

    return ObservationCodec((c, h, w), True, (), encode)


def one_hot_codec(n: int) -> ObservationCodec:
    """The codec of an observation that already is the one-hot of one of `n` states."""
    return ObservationCodec(
        (n,), False, (Segment("onehot", n),), lambda x: np.asarray(x, dtype=np.float32)
    )


def make_codec(space: spaces.Space) -> ObservationCodec:
    """The codec for an observation space.

    Raises:
        EnvRefusedError: if the space has no numeric part at all.
    """
    if _is_image(space):
        assert isinstance(space, spaces.Box)
        return image_codec(space)
    parts = _vector_parts(space)
    if not parts or math.prod(vector_codec(parts).shape) == 0:
        raise EnvRefusedError(
            f"the observation space {space} has no numeric part; accepted: Discrete, "
            "MultiDiscrete, MultiBinary, Box (vectors or (H, W, C) images), and Dict / Tuple of "
            "these"
        )
    return vector_codec(parts)
