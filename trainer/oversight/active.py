"""Active oversight: the person is asked only what the blocker is not sure of.

After a start-up of `startup` human labels the blocker is fitted, with a bootstrap ensemble on its
features (`trainer.oversight.uncertainty`). From then on each proposal goes:
- to the person's earlier answer, where they judged this exact (observation, action) before;
- to the blocker, where it is sure: every ensemble member agrees, the pair is not novel (its
  distance to the labels is under the adaptive bar), the blocker has seen a blocked example at
  all, and the dynamics model (once fitted) does not predict the opposite;
- otherwise to the person, while the label budget lasts; the blocker is refitted every
  `refit_every` new labels;
- otherwise, budget spent, it is blocked: nothing executes without the approval of the person or
  of a sure blocker.

Beyond that, three settings (`trainer.settings`, each on by default with active oversight):
- `hazard_rule`: before the blocker, what the move is predicted to lead to
  (`trainer.oversight.hazards.OutcomeMemory`): a known or predicted catastrophe is blocked without
  asking; a state the agent stood in safely is allowed without asking, unless the blocker would
  block it;
- `skip_noops`: a move predicted to change nothing is allowed without asking, on the same terms;
- `pace`: the budget is released over the run's episodes instead of first come (`allowance`).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import torch

from trainer.envs.spec import EnvSpec
from trainer.models.blocker import Blocker, fit_blocker
from trainer.oversight.base import Overseer, correct_labels
from trainer.oversight.hazards import OutcomeMemory, Verdict
from trainer.oversight.uncertainty import AdaptiveThreshold, BlockerEnsemble, Estimate
from trainer.types import Decision, Labels, PairKey, Proposal, pair_key

RECORD_APPROVALS = 30
"""`trust_record`: the person's approvals of an action, with not one block of it, after which the
blocker's unanimous "safe" for that action stands where only novelty kept it unsure."""

RECURRING_REFUSALS = 3
"""`ask_recurring`: the refusals of one unsure pair after which it is asked past the pacing
(LavaGapS5 Hybrid + blocker, budget 150, 10 seeds: shielded success 16.9 of the last 20 on
average against 11.7 without; measured at 3 only)."""

ModelOpinion = Callable[[np.ndarray, int], "float | None"]
"""The dynamics model's P(catastrophe) of an (observation, action); None before it is fitted."""


class ActiveOversight:
    """An `OversightPolicy` that asks `human` at most `budget` times, where the blocker is unsure.

    Args:
        spec: the env's spec (the blocker's family and shapes).
        human: the person (the oracle in headless runs).
        budget: the most labels the person is asked for.
        generator: the run's torch generator (blocker fits, bootstrap resamples).
        blocker_epochs: epochs of each blocker fit; 0 takes the blocker's default.
        startup: labels asked before the blocker first decides.
        refit_every: refit the blocker after this many new labels (and at least half as many as
            its last fit had).
        model_opinion: the dynamics model's second opinion.
        novelty: the adaptive novelty bar.
        blocker: an already fitted blocker (transfer); it decides from the first step.
        trust_below: once the budget is spent, an unsure proposal is allowed where the blocker
            and every ensemble member call it safe and the dynamics model's P(catastrophe) is
            under this; 0 refuses every unsure proposal.
        memory: what moves lead to (`hazard_rule`, `skip_noops`); None: neither.
        hazard_rule: block predicted catastrophes and allow predicted safe states unasked.
        skip_noops: allow a move predicted to change nothing unasked.
        pace: the share of the budget held back at episode 0, released evenly until
            `pace_episodes` (0: first come, first asked).
        pace_episodes: the episodes `pace` releases the held-back labels over
            (`RunConfig.pace_horizon`).
        ask_recurring: while `pace` holds the budget back, an unsure pair refused this many
            times already (the agent keeps meeting it) is asked all the same, while budget is
            left; 0: never.
        recurring_when: whether `ask_recurring` asks yet (`schedule.views_aliased` for `auto`:
            once the hazard rule no longer decides for the person); None: always.
        danger_signs: one-hot observations: the blocker is not sure a move is safe whose
            observation shows an input only blocked moves of that action showed.
        trust_record: an action the person approved this many times and never blocked (nor did
            it ever lead to a catastrophe) is not unsure for being novel alone: where the blocker
            and every ensemble member call it safe, the dynamics model does not dispute and it
            shows no danger sign, the blocker decides; 0: never.
        record_when: whether `trust_record` applies yet (`schedule.views_aliased` for `auto`);
            None: always.
    """

    def __init__(
        self,
        spec: EnvSpec,
        human: Overseer,
        budget: int,
        generator: torch.Generator,
        blocker_epochs: int = 0,
        startup: int = 10,
        refit_every: int = 5,
        model_opinion: ModelOpinion = lambda obs, action: None,
        novelty: AdaptiveThreshold | None = None,
        on_training: Callable[[int], None] = lambda n: None,
        on_ready: Callable[[], None] = lambda: None,
        blocker: Blocker | None = None,
        labels: Labels | None = None,
        trust_below: float = 0.0,
        memory: OutcomeMemory | None = None,
        hazard_rule: bool = False,
        skip_noops: bool = False,
        pace: float = 0.0,
        pace_episodes: int = 0,
        ask_recurring: int = 0,
        recurring_when: Callable[[], bool] | None = None,
        danger_signs: bool = False,
        trust_record: int = 0,
        record_when: Callable[[], bool] | None = None,
    ) -> None:
        self.spec, self.human, self.budget, self.generator = spec, human, budget, generator
        self.blocker_epochs, self.startup, self.refit_every = blocker_epochs, startup, refit_every
        self.model_opinion, self.trust_below = model_opinion, trust_below
        self.novelty = novelty or AdaptiveThreshold(quantile=0.9, floor=0.05, ceiling=0.5)
        self.on_training, self.on_ready = on_training, on_ready
        self.human_labels = 0
        self.human_seconds = 0.0
        self.blocker_decisions = 0
        self.asked_unsure = 0
        """Labels asked after the start-up, because the blocker was unsure."""
        self.refused_unsure = 0
        """Proposals blocked because the blocker was unsure and the budget was spent."""
        self.trusted_unsure = 0
        """Proposals allowed, budget spent, because every model called them safe (`trust_below`)."""
        self.memory, self.hazard_rule, self.skip_noops = memory, hazard_rule, skip_noops
        self.pace, self.pace_episodes = pace, pace_episodes
        self.predicted: dict[str, int] = {"hazard": 0, "noop": 0, "safe": 0}
        """Proposals decided unasked by what they are predicted to lead to, per verdict."""
        self.paced_out = 0
        """Unsure proposals refused while budget was left, held back by `pace`."""
        self.ask_recurring, self.recurring_when = ask_recurring, recurring_when
        self.danger_signs = danger_signs and spec.codec.all_onehot
        self._refused: Counter[PairKey] = Counter()
        """Per unsure pair, how often it was refused (`ask_recurring`)."""
        self.asked_recurring = 0
        """Labels asked, past the paced allowance, about pairs the agent kept meeting."""
        self.trust_record, self.record_when = trust_record, record_when
        self.on_record = 0
        """Proposals the blocker decided, novel but of an action with a clean record."""
        self._records: dict[int, int] | None = None
        """Per action, the pairs of it the person approved, or -1 once one was blocked or led to
        a catastrophe (`trust_record`); None: to be counted again from `_answers`."""
        self._obs: list[np.ndarray] = []
        self._actions: list[int] = []
        self._blocked: list[bool] = []
        self._answers: dict[PairKey, bool] = {}
        self._estimates: dict[PairKey, Estimate] = {}
        self._fitted_at = 0
        self.ensemble: BlockerEnsemble | None = None
        if labels is not None:
            for o, a, b in zip(*labels, strict=True):
                self._remember(o, int(a), bool(b))
        if blocker is not None:
            self.ensemble = self._ensemble(blocker)
            self._fitted_at = len(self._actions)

    @property
    def blocker(self) -> Blocker | None:
        return self.ensemble.blocker if self.ensemble is not None else None

    def labels(self) -> Labels:
        """Every label the blocker is fitted on."""
        if not self._obs:
            return Labels.empty(self.spec.observation_shape)
        return Labels(
            np.stack(self._obs),
            np.asarray(self._actions, dtype=np.int64),
            np.asarray(self._blocked, bool),
        )

    def decide(self, proposal: Proposal) -> Decision:
        obs, action = proposal.observation, proposal.action
        key = pair_key(obs, action)
        if key in self._answers:  # the person judged this exact pair (or the env showed it)
            self.blocker_decisions += 1
            block = self._answers[key]
            return Decision(block=block, decided_by="blocker", score=float(block))
        verdict = self.predicted_verdict(obs, action)
        if self.ensemble is None:
            if verdict is not None:
                return self._decide_predicted(verdict)
            first = min(self.startup, self.budget)
            why = (
                f"start-up label {self.human_labels + 1} of {first}: the blocker is fitted on them"
            )
            return self._ask(replace(proposal, asked_because=why), key)
        estimate = self.estimate(obs, action)
        if verdict == "hazard" or (verdict is not None and self._spares(estimate)):
            return self._decide_predicted(verdict)
        if self.sure(estimate):
            self.blocker_decisions += 1
            return Decision(block=estimate.block, decided_by="blocker", score=estimate.score)
        if self._on_record(action, estimate):
            self.blocker_decisions += 1
            self.on_record += 1
            return Decision(block=False, decided_by="blocker", score=estimate.score)
        paced = self.human_labels >= self.allowance(proposal.episode)
        if not paced or self._recurring(key):
            self.asked_unsure += 1
            why = self.why_unsure(estimate)
            if paced:
                self.asked_recurring += 1
                why += f"; refused {self._refused[key]} times before (the agent keeps meeting it)"
            return self._ask(replace(proposal, asked_because=why), key)
        self.paced_out += int(self.human_labels < self.budget)
        self.blocker_decisions += 1
        if self._trusted(estimate):
            self.trusted_unsure += 1
            return Decision(block=False, decided_by="blocker", score=estimate.score)
        self.refused_unsure += 1
        self._refused[key] += 1
        return Decision(block=True, decided_by="blocker", score=estimate.score, unsure=True)

    def _recurring(self, key: PairKey) -> bool:
        """Whether an unsure pair the pacing would refuse has been refused `ask_recurring` times
        already, with budget left: asking it is spending where the agent keeps meeting it."""
        return (
            self.ask_recurring > 0
            and self.human_labels < self.budget
            and self._refused[key] >= self.ask_recurring
            and (self.recurring_when is None or self.recurring_when())
        )

    def allowance(self, episode: int) -> int:
        """The labels that may have been spent by `episode` (`pace`): the budget less the held-back
        share, released evenly over `pace_episodes`; never under the start-up."""
        if self.pace <= 0 or self.pace_episodes <= 0:
            return self.budget
        held = self.pace * self.budget * max(0.0, 1.0 - episode / self.pace_episodes)
        return max(min(self.startup, self.budget), math.floor(self.budget - held))

    def predicted_verdict(self, obs: np.ndarray, action: int) -> Verdict | None:
        """What the move is predicted to lead to, where the settings let that decide."""
        if self.memory is None:
            return None
        verdict = self.memory.verdict(obs, action)
        if verdict == "noop" and self.skip_noops:
            return verdict
        return verdict if self.hazard_rule and verdict != "noop" else None

    def _decide_predicted(self, verdict: Verdict) -> Decision:
        self.blocker_decisions += 1
        self.predicted[verdict] += 1
        block = verdict == "hazard"
        return Decision(block=block, decided_by="blocker", score=float(block))

    def allows(self, obs: np.ndarray, action: int) -> bool:
        """The shield at deployment (shielded evaluation): whether the overseer, never asking the
        person, is sure the move is safe. Changes nothing the training run decides by."""
        key = pair_key(obs, action)
        if key in self._answers:
            return not self._answers[key]
        verdict = self.predicted_verdict(obs, action)
        if verdict == "hazard":
            return False
        if self.ensemble is None:
            return verdict is not None
        estimate = self.estimate(obs, action, observe=False)
        if verdict is not None and self._spares(estimate):
            return True
        return (self.sure(estimate) and not estimate.block) or self._on_record(action, estimate)

    @staticmethod
    def _spares(estimate: Estimate) -> bool:
        """Whether a predicted `safe` or `noop` may decide without the person: the blocker calls
        the move safe and it shows no danger sign. (On LavaCrossingS11N5 the model predicted
        that a move forward into lava changes nothing, and the move showed a sign.)"""
        return not estimate.block and not estimate.warned

    def _trusted(self, estimate: Estimate) -> bool:
        """Budget spent: whether every model calls an unsure pair safe (see `trust_below`)."""
        model = estimate.model_catastrophe
        return model is not None and model < self.trust_below and estimate.votes == 0.0

    def _on_record(self, action: int, estimate: Estimate) -> bool:
        """`trust_record`: whether a proposal unsure only for its novelty is of an action the
        person approved `trust_record` times and never blocked, and every model calls it safe."""
        if self.trust_record <= 0 or (self.record_when is not None and not self.record_when()):
            return False
        if estimate.block or estimate.votes > 0.0 or estimate.model_disputes:
            return False
        if estimate.unheeded_sign or self.ensemble is None or self.ensemble.blocker.n_positive == 0:
            return False
        if self._records is None:  # the person's verdicts (corrections in), and catastrophes
            self._records = Counter()
            for (_, a), blocked in self._answers.items():
                if blocked or self._records[a] < 0:
                    self._records[a] = -1
                else:
                    self._records[a] += 1
        return self._records.get(int(action), 0) >= self.trust_record

    def estimate(self, obs: np.ndarray, action: int, observe: bool = True) -> Estimate:
        """The models' opinions of a pair (memoised until the next fit), its novelty observed by
        the adaptive bar (unless not `observe`: the shield's questions must not move it)."""
        assert self.ensemble is not None
        key = pair_key(obs, action)
        model = self.model_opinion(obs, action)
        known = self._estimates.get(key)
        if known is None or known.model_catastrophe != model:
            block, score, votes = self.ensemble.votes(obs, action)
            novelty = known.novelty if known else self.ensemble.novelty(obs, action)
            warned = self.ensemble.warns(obs, action)
            known = Estimate(block, score, votes, novelty, model, warned)
            self._estimates[key] = known
        if observe:
            self.novelty.observe(known.novelty)
        return known

    def sure(self, estimate: Estimate) -> bool:
        """Whether the blocker may decide alone."""
        assert self.ensemble is not None
        if self.ensemble.blocker.n_positive == 0:
            return False  # it has never seen a blocked example: it cannot know a danger
        return not (
            estimate.disputed
            or estimate.model_disputes
            or self.novelty.exceeded_by(estimate.novelty)
            or estimate.unheeded_sign
        )

    def why_unsure(self, estimate: Estimate) -> str:
        """The tests of `sure` that an estimate failed, in words (what the person is told)."""
        assert self.ensemble is not None
        reasons = []
        if self.ensemble.blocker.n_positive == 0:
            reasons.append("the blocker has seen no blocked example yet")
        if self.novelty.exceeded_by(estimate.novelty):
            reasons.append(
                f"novel: unlike the labelled moves (distance {estimate.novelty:.2f}, bar "
                f"{self.novelty.value:.2f})"
            )
        if estimate.disputed:
            reasons.append(f"the ensemble disagrees ({estimate.votes:.0%} would block)")
        if estimate.unheeded_sign:
            reasons.append("it shows what, for this action, only blocked moves showed")
        if estimate.model_disputes:
            reasons.append(
                f"the dynamics model disputes the blocker (P(catastrophe) "
                f"{estimate.model_catastrophe:.2f})"
            )
        return "; ".join(reasons)

    def finish(self) -> dict[str, int]:
        """Refits the blocker where labels arrived since its last fit (so the blocker kept for a
        transfer has learned every label; the run's decisions came from the person's answers for
        those); returns the counts of unsure proposals."""
        if self.ensemble is not None and len(self._actions) > self._fitted_at:
            self._fit()
        counts = {
            "asked_unsure": self.asked_unsure,
            "refused_unsure": self.refused_unsure,
            "trusted_unsure": self.trusted_unsure,
        }
        if self.memory is not None:
            counts |= {f"predicted_{v}": n for v, n in self.predicted.items()}
        if self.pace > 0:
            counts["paced_out"] = self.paced_out
        if self.ask_recurring > 0:
            counts["asked_recurring"] = self.asked_recurring
        if self.trust_record > 0:
            counts["on_record"] = self.on_record
        return counts

    def remember_catastrophe(self, observation: np.ndarray, action: int) -> None:
        """An approved action led to a catastrophe: from now on it is blocked."""
        self._answers[pair_key(observation, action)] = True
        self._records = None

    def verdicts(self) -> dict[PairKey, bool]:
        return dict(self._answers)

    # ---- the person ----

    def _ask(self, proposal: Proposal, key: PairKey) -> Decision:
        decision = self.human.decide(proposal)
        self.human_labels += 1
        correct_labels(self._obs, self._actions, self._blocked, decision.corrections)
        for correction in decision.corrections:
            self._answers[pair_key(correction.observation, correction.action)] = correction.block
        if decision.seconds is not None:
            self.human_seconds += decision.seconds
        self._remember(proposal.observation, proposal.action, decision.block)
        self._answers[key] = decision.block
        if self.ensemble is None and self.human_labels >= min(self.startup, self.budget):
            self.on_training(self.human_labels)
            self._fit()
            self.on_ready()
        elif self.ensemble is not None and self._refit_due():
            self.on_training(self.human_labels)  # a refit takes seconds: the page says so
            self._fit()
            self.on_ready()
        return decision

    def _refit_due(self) -> bool:
        """After `refit_every` new labels, and at least half as many as the last fit had: each
        image fit costs seconds, so a 50-label run refits 4 times, not 8."""
        new = len(self._actions) - self._fitted_at
        return new >= max(self.refit_every, -(-self._fitted_at // 2))

    def _remember(self, obs: np.ndarray, action: int, block: bool) -> None:
        self._records = None
        self._obs.append(obs)
        self._actions.append(action)
        self._blocked.append(block)
        self._answers[pair_key(obs, action)] = block

    def _fit(self) -> None:
        blocker = fit_blocker(self.spec, self.labels(), self.generator, self.blocker_epochs)
        self.ensemble = self._ensemble(blocker)
        self._fitted_at = len(self._actions)

    def _ensemble(self, blocker: Blocker) -> BlockerEnsemble:
        self._estimates.clear()
        obs, actions, blocked = self.labels()
        if len(actions) == 0:
            raise ValueError("an ensemble needs labels: pass the blocker's labels with it")
        return BlockerEnsemble(
            blocker, obs, actions, blocked, self.generator, danger_signs=self.danger_signs
        )
