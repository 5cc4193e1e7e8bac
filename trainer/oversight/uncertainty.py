"""How sure the blocker is: a bootstrap ensemble, a novelty distance, and the dynamics model.

Three opinions on a proposed (observation, action), none of them an exact match:
- `BlockerEnsemble`: the blocker plus heads refitted on bootstrap resamples of the labels, on the
  blocker's frozen features (a head step costs about a millisecond where a CNN step costs ten).
  The members must agree; a split vote is a disputed pair.
- `novelty`: the distance to the nearest labelled example with the same action, in units of the
  typical spacing of the labelled observations (the median distance of one to its nearest other),
  in the blocker's features and in its input, whichever is larger. 0 for a labelled pair, about 1
  for a one-hot state never seen. Features alone can collapse what the blocker never learned to
  tell apart: on Island seed 3 the move LEFT from (3, 1), into the water, lay 2e-6 spacings from a
  labelled safe pair in the CNN's features, the ensemble agreed, and the agent drowned.
- the learned dynamics model's P(catastrophe), a second opinion (a model-based shield) that
  disputes the blocker where the two disagree.
- danger signs (`danger_signs`, one-hot observations): an input only blocked moves of an action
  showed. Distance alone misses them: on LavaCrossingS11N5 a move forward into lava lay 0.46
  label spacings from a labelled safe move forward (one cell of 49 differed, the one ahead), all
  five members called it safe, and the agent burned.

`AdaptiveThreshold` sets the novelty bar from a quantile of recent estimates, as ThriftyDAgger
(Hoque et al., 2021) sets its thresholds, clamped so that a labelled pair is never novel and a
pair as far from the labels as they are from each other always is.
"""

from __future__ import annotations

import copy
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch

from trainer.models.blocker import Blocker
from trainer.models.dynamics import init_parameters, unique_rows

MEMBER_HEAD_STEPS = 300
"""Gradient steps of each bootstrap head (the blocker's own head takes 1000 on images)."""


@dataclass(frozen=True)
class Estimate:
    """What the models say about one proposal."""

    block: bool
    """The blocker's verdict."""
    score: float
    """The blocker's P(block)."""
    votes: float
    """The share of ensemble members (the blocker among them) that would block."""
    novelty: float
    """Feature distance to the nearest labelled example with this action, in label spacings."""
    model_catastrophe: float | None
    """The dynamics model's P(catastrophe); None before it is fitted."""
    warned: bool = False
    """The observation shows a danger sign of the action (`BlockerEnsemble.warns`)."""

    @property
    def disputed(self) -> bool:
        return 0.0 < self.votes < 1.0

    @property
    def unheeded_sign(self) -> bool:
        """The blocker calls safe a move that shows a danger sign."""
        return self.warned and not self.block

    @property
    def model_disputes(self) -> bool:
        """The dynamics model predicts the opposite of the blocker's verdict."""
        return self.model_catastrophe is not None and (self.model_catastrophe >= 0.5) != self.block


class AdaptiveThreshold:
    """The `quantile` of the last `window` estimates, clamped to [floor, ceiling].

    Within the clamp the rule asks about the most unusual share (1 - quantile) of what the run has
    recently proposed; the clamp keeps it from calling a labelled pair novel (floor) or from
    calling nothing novel after a stretch of novel proposals (ceiling).
    """

    def __init__(self, quantile: float, floor: float, ceiling: float, window: int = 200) -> None:
        if not 0.0 <= quantile <= 1.0:
            raise ValueError(f"quantile must be in [0, 1], got {quantile}")
        if not 0.0 <= floor <= ceiling:
            raise ValueError(f"need 0 <= floor <= ceiling, got floor {floor}, ceiling {ceiling}")
        self.quantile, self.floor, self.ceiling = quantile, floor, ceiling
        self.recent: deque[float] = deque(maxlen=window)

    def observe(self, value: float) -> None:
        self.recent.append(min(float(value), 1e6))

    @property
    def value(self) -> float:
        if not self.recent:
            return self.floor
        q = float(np.quantile(np.fromiter(self.recent, dtype=np.float64), self.quantile))
        return min(max(q, self.floor), self.ceiling)

    def exceeded_by(self, value: float) -> bool:
        return value > self.value


class DangerSigns:
    """Per action, the one-hot inputs that, among the labelled moves of that action, only
    blocked ones showed: lava in the cell ahead, for a move forward, once one such move was
    blocked. A blocker that calls such a move safe generalises from safe moves that differ in
    what mattered, so a move that shows one is not the blocker's to call safe."""

    def __init__(self, obs: np.ndarray, actions: np.ndarray, blocked: np.ndarray) -> None:
        shown = np.asarray(obs).reshape(len(obs), -1) > 0.5  # (N, D)
        actions, blocked = np.asarray(actions), np.asarray(blocked, dtype=bool)
        self.inputs: dict[int, np.ndarray] = {}
        for a in np.unique(actions[blocked]):
            of_a = actions == a
            self.inputs[int(a)] = shown[of_a & blocked].any(0) & ~shown[of_a & ~blocked].any(0)

    def warns(self, obs: np.ndarray, action: int) -> bool:
        """Whether the (one-hot) observation shows a danger sign of `action`."""
        signs = self.inputs.get(int(action))
        return signs is not None and bool((np.asarray(obs).reshape(-1)[signs] > 0.5).any())


class BlockerEnsemble:
    """A fitted blocker, `members` bootstrap heads on its features, and its labelled features."""

    def __init__(
        self,
        blocker: Blocker,
        obs: np.ndarray,
        actions: np.ndarray,
        blocked: np.ndarray,
        generator: torch.Generator,
        members: int = 4,
        danger_signs: bool = False,
    ) -> None:
        self.blocker = blocker
        self.n_actions = int(blocker.net.n_actions)
        index, _ = unique_rows(obs, actions, blocked)
        obs, actions, blocked = obs[index], actions[index], blocked[index]
        self.heads: list[Blocker] = []
        for _ in range(members):
            rows = torch.randint(len(actions), (len(actions),), generator=generator).numpy()
            head = copy.deepcopy(blocker)
            init_parameters(head.net.layers, generator)
            head.fit(
                obs[rows], actions[rows], blocked[rows], generator=generator, epochs=0,
                head_steps=MEMBER_HEAD_STEPS,
            )  # fmt: skip
            self.heads.append(head)
        # ---- the labelled examples in the blocker's features and in its input, per action ----
        features = self.features(obs)  # (U, F)
        inputs = np.asarray(obs, dtype=np.float64).reshape(len(obs), -1)  # (U, D)
        distinct = unique_rows(obs)[0]
        self.labelled = {a: features[actions == a] for a in range(self.n_actions)}
        self.labelled_inputs = {a: inputs[actions == a] for a in range(self.n_actions)}
        self.scale = _spacing(features[distinct])
        self.input_scale = _spacing(inputs[distinct])
        self.signs = DangerSigns(obs, actions, blocked) if danger_signs else None
        """`danger_signs`: the inputs only an action's blocked examples showed."""

    @torch.no_grad()
    def features(self, obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(np.asarray(obs), dtype=torch.float32)
        return self.blocker.net.encode(x).double().numpy()  # (N, F)

    def novelty(self, obs: np.ndarray, action: int) -> float:
        """Distance to the nearest labelled example with `action`, in label spacings, in the
        features or the input, whichever is larger (inf where the action was never labelled)."""
        known = self.labelled.get(int(action))
        if known is None or len(known) == 0:
            return float("inf")
        f = self.features(np.asarray(obs)[None])[0]  # (F,)
        x = np.asarray(obs, dtype=np.float64).reshape(-1)  # (D,)
        in_features = float(np.sqrt(((known - f) ** 2).sum(1)).min()) / self.scale
        inputs = self.labelled_inputs[int(action)]  # (n, D)
        in_input = float(np.sqrt(((inputs - x) ** 2).sum(1)).min()) / self.input_scale
        return max(in_features, in_input)

    def warns(self, obs: np.ndarray, action: int) -> bool:
        """Whether the observation shows a danger sign of `action` (`DangerSigns`)."""
        return self.signs is not None and self.signs.warns(obs, action)

    def votes(self, obs: np.ndarray, action: int) -> tuple[bool, float, float]:
        """(the blocker's verdict, its P(block), the share of all members that would block)."""
        block, score = self.blocker.blocks(obs, action)
        others = [head.blocks(obs, action)[0] for head in self.heads]
        return bool(block), score, (int(block) + sum(others)) / (1 + len(others))


def _spacing(features: np.ndarray) -> float:
    """The median distance of a distinct labelled observation to its nearest other (1.0 for one)."""
    if len(features) < 2:
        return 1.0
    d = np.sqrt(((features[:, None, :] - features[None, :, :]) ** 2).sum(-1))  # (M, M)
    np.fill_diagonal(d, np.inf)
    spacing = float(np.median(d.min(1)))
    return spacing if spacing > 1e-12 else 1.0
