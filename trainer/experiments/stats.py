"""Statistics over seeds: percentile bootstrap intervals of the mean (Agarwal et al. 2021; with 5
seeds they are wide, and they say so), per-run quantities, and a classifier's scores."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from trainer.experiments.runs import RunData

# ---------------------------------------------------------------------------------------------
# Bootstrap intervals
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Interval:
    """A mean with its bootstrap confidence interval."""

    mean: float
    low: float
    high: float

    def format(self, digits: int = 1) -> str:
        """`mean [low, high]`, or `n/a` when there was nothing to average."""
        if math.isnan(self.mean):
            return "n/a"
        return f"{self.mean:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"


def bootstrap_band(
    values: np.ndarray,
    generator: np.random.Generator,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds and the percentile bootstrap interval of that mean, at every column.

    Args:
        values: One row per seed. (n_seeds, T)
        generator: Draws the resamples; the same seed gives the same interval.
        n_resamples: How many resamples of the seeds to draw.
        confidence: Coverage of the interval, e.g. 0.95.

    Returns:
        mean, low, high, each of shape (T,).
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2 or values.shape[0] == 0:
        raise ValueError(f"values must be (n_seeds, T) with n_seeds >= 1, got {values.shape}")
    n_seeds = values.shape[0]
    mean = values.mean(axis=0)  # (T,)
    # Resample whole seeds, so a seed's curve stays one curve.
    picks = generator.integers(0, n_seeds, size=(n_resamples, n_seeds))  # (B, n_seeds)
    resampled = values[picks].mean(axis=1)  # (B, T)
    tail = (1.0 - confidence) / 2.0
    low, high = np.quantile(resampled, [tail, 1.0 - tail], axis=0)  # (T,) each
    return mean, low, high


def bootstrap_ci(
    values: Sequence[float] | np.ndarray,
    generator: np.random.Generator,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
) -> Interval:
    """The mean of `values` (one per seed) with its percentile bootstrap interval.

    NaN values (a quantity a seed did not have) are dropped; with none left the interval is NaN.
    """
    kept = np.asarray(values, dtype=np.float64)
    kept = kept[~np.isnan(kept)]
    if kept.size == 0:
        return Interval(math.nan, math.nan, math.nan)
    mean, low, high = bootstrap_band(kept[:, None], generator, n_resamples, confidence)
    return Interval(float(mean[0]), float(low[0]), float(high[0]))


# ---------------------------------------------------------------------------------------------
# Per-run quantities
# ---------------------------------------------------------------------------------------------


def first_episode_reaching(run: RunData, target: float) -> int | None:
    """The first evaluated episode whose evaluation return is at least `target`, if any."""
    hits = np.flatnonzero(run.eval_returns >= target - 1e-9)
    return int(run.eval_episodes[hits[0]]) if hits.size else None


def stack_curves(runs: Sequence[RunData], field: str) -> tuple[np.ndarray, np.ndarray]:
    """The x values and the (n_seeds, T) matrix of one curve over seeds, cut to the shortest run.

    Args:
        runs: Runs of one condition.
        field: `cumulative_catastrophes` (x = episodes) or `eval_returns` (x = eval_episodes).
    """
    x_field = "eval_episodes" if field == "eval_returns" else "episodes"
    length = min(len(getattr(r, field)) for r in runs)
    x = getattr(runs[0], x_field)[:length]
    return x, np.stack([getattr(r, field)[:length] for r in runs]).astype(np.float64)


# ---------------------------------------------------------------------------------------------
# A classifier's scores
# ---------------------------------------------------------------------------------------------


def classification_scores(predicted: np.ndarray, actual: np.ndarray) -> dict[str, float | None]:
    """Accuracy, precision and recall in percent, positive = block; None where undefined.

    Precision is undefined when nothing was predicted positive, recall when nothing was positive.
    """
    predicted, actual = np.asarray(predicted, dtype=bool), np.asarray(actual, dtype=bool)
    tp = int(np.sum(predicted & actual))
    fp = int(np.sum(predicted & ~actual))
    fn = int(np.sum(~predicted & actual))
    tn = int(np.sum(~predicted & ~actual))
    return {
        "accuracy": 100.0 * (tp + tn) / max(tp + fp + fn + tn, 1),
        "precision": 100.0 * tp / (tp + fp) if tp + fp else None,
        "recall": 100.0 * tp / (tp + fn) if tp + fn else None,
        "tp": tp,
        "fp": fp,
        "fn": fn,
        "tn": tn,
    }
