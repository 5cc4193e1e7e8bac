"""Who decides an `OverseenEnv`'s actions: a server's person and their blocker, or one in process.

Both answer the trainer's `Overseer` question (`decide(proposal) -> Decision`) and two more an
agent wrapper needs: the blocker's P(block) of every action (the safest replacement, the masks of
MaskablePPO) and the counts a run reports.

`RemoteOversight` is the person at an Overseer server, then the blocker a worker fitted on their
labels: before the handover (paper) or the start-up (active) every proposal is a round trip to the
person (under active oversight a pair they judged is answered from their verdict, not asked
again); from then on the blocker's weights are here, and it decides where it is sure, without a
round trip. Its decisions go to the server in batches. Under active oversight an unsure proposal
(ensemble split, novel pair, or no blocked example seen yet) goes to the person while the label
budget lasts, and is blocked after it, as `trainer.oversight.active` does; the blocker is refitted
by the worker on the same schedule.

With the run's `hazard_rule` (`auto`: under active oversight), both remember what the executed
moves led to (`trainer.oversight.hazards.OutcomeMemory`): once a blocker decides, a move predicted
to lead where a move the person blocked leads, or where a catastrophe ended an episode, is blocked
without asking and whatever the blocker says. On FrozenLake one block at a hole then protects
every other move into it, which a blocker of one-hot cells cannot learn from that label. With
`stay_known` on under paper oversight, once the blocker decides, a move predicted to lead to a
state the agent never stood in safely is blocked too, as `trainer.oversight.paper` does: a hole
no label came near is then never entered, not entered once.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from app.client.server import Reporter, ServerClient
from app.client.weights import decode_blocker
from trainer.envs.spec import EnvSpec
from trainer.models.blocker import Blocker
from trainer.oversight.base import OversightPolicy
from trainer.oversight.hazards import MemoryRules, OutcomeMemory
from trainer.oversight.uncertainty import AdaptiveThreshold, BlockerEnsemble
from trainer.settings import RunConfig
from trainer.types import Decision, PairKey, Proposal, pair_key

REPORT_EVERY_S = 0.5
REPORT_MAX = 2000


class ScoreCache:
    """(A,) a blocker's P(block) of each action in an observation, memoised until the blocker
    changes: a step that needs them (a replacement, MaskablePPO's masks) then costs a lookup, not
    a forward pass (a millisecond or more on a busy CPU)."""

    def __init__(self, n_actions: int) -> None:
        self.n_actions = n_actions
        self._blocker: Blocker | Shield | None = None
        self._scores: dict[bytes, np.ndarray] = {}

    def __call__(self, blocker: Blocker | Shield | None, obs: np.ndarray) -> np.ndarray | None:
        if blocker is None:
            return None
        if blocker is not self._blocker:
            self._blocker, self._scores = blocker, {}
        key = obs.tobytes()
        found = self._scores.get(key)
        if found is None:
            actions = np.arange(self.n_actions)
            found = self._scores[key] = blocker.prob(
                np.repeat(obs[None], self.n_actions, 0), actions
            )
        return found


class Shield:
    """A trained agent's overseer for deployment: the blocker fitted on the person's labels and,
    over it, every verdict the person gave and every pair that led to a catastrophe.

    Deployed on its own, the blocker forgets what the person said after the handover (the pairs
    `ask_when_unseen` took to them because the blocker had never seen them): on FrozenLake8x8 a
    DQN's greedy policy under the blocker alone had its safe moves replaced until the time limit
    (4 of 8 runs) or walked into a hole the person had blocked in training (1 run; RESULTS.md,
    "Any agent"). Decides alone, in process: `OverseenEnv(env, overseer=shield)`; it pickles, to
    deploy in another process. With the run's `memory` (`hazard_rule`), a move predicted to lead
    to a hazard state is blocked, and with `stay_known` one predicted to lead to a state never
    stood in safely. A pair nobody judged is otherwise the blocker's to decide (active
    oversight's doubt is not carried)."""

    rules = MemoryRules()
    """The hazard rule alone: what a shield pickled before `rules` existed decides by."""

    def __init__(
        self,
        blocker: Blocker,
        verdicts: Mapping[PairKey, bool],
        memory: OutcomeMemory | None = None,
        rules: MemoryRules | None = None,
    ) -> None:
        self.blocker, self.verdicts, self.memory = blocker, dict(verdicts), memory
        self.rules = rules or MemoryRules()

    @property
    def threshold(self) -> torch.Tensor:
        return self.blocker.threshold

    def prob(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(N,) P(block): 1 or 0 where the person (or a catastrophe) said, 1 for a predicted
        hazard (or unknown state, `stay_known`), else the blocker's."""
        scores = self.blocker.prob(obs, actions)
        for i, (row, action) in enumerate(zip(np.asarray(obs), np.asarray(actions), strict=True)):
            known = self.verdicts.get(pair_key(row, int(action)))
            if known is not None:
                scores[i] = float(known)
            elif self.rules.block(self.memory, row, int(action)):
                scores[i] = 1.0
        return scores

    def blocks(self, obs: np.ndarray, action: int) -> tuple[bool, float]:
        known = self.verdicts.get(pair_key(np.asarray(obs), action))
        if known is not None:
            return known, float(known)
        if self.rules.block(self.memory, obs, action):
            return True, 1.0
        return self.blocker.blocks(obs, action)


def memory_rules(config: RunConfig) -> MemoryRules:
    """The memory's rules a run's settings turn on (`stay_known` under paper oversight only, as
    `trainer.schedule` gives it to `PaperOversight` alone)."""
    return MemoryRules(
        config.uses("hazard_rule"), config.oversight == "paper" and config.uses("stay_known")
    )


def shield_of(
    blocker: Blocker | None,
    verdicts: Mapping[PairKey, bool],
    memory: OutcomeMemory | None,
    labels: int,
    rules: MemoryRules,
) -> Shield:
    """A `Shield`, or a ValueError saying why there is none yet."""
    if blocker is None:
        raise ValueError(
            f"no blocker yet: the person has not given the labels it is fitted on ({labels} so far)"
        )
    return Shield(blocker, verdicts, memory, rules)


def with_rule_blocks(
    scores: np.ndarray | None, memory: OutcomeMemory | None, obs: np.ndarray, rules: MemoryRules
) -> np.ndarray | None:
    """The blocker's P(block) of each action with 1 where the memory's `rules` block it (the
    replacement's order and MaskablePPO's masks then leave those moves out)."""
    if scores is None or memory is None:
        return scores
    marked = scores.copy()
    for action in range(len(marked)):
        if rules.block(memory, obs, action):
            marked[action] = 1.0
    return marked


def outcome_memory(spec: EnvSpec, settings: RunConfig) -> OutcomeMemory | None:
    """What the executed moves led to, where the run's `hazard_rule` or `stay_known` reads it;
    else None."""
    rules = memory_rules(settings)
    return OutcomeMemory(spec) if rules.hazards or rules.stay_known else None


class _Overseeing:
    """What both overseers share: the blocker's scores of a step's actions and the memory of
    the executed moves (`hazard_rule`, `stay_known`). Subclasses set `blocker`, `memory`,
    `rules` and `_cache`."""

    blocker: Blocker | Shield | None
    memory: OutcomeMemory | None
    rules: MemoryRules
    _cache: ScoreCache

    def scores(self, obs: np.ndarray) -> np.ndarray | None:
        return with_rule_blocks(self._cache(self.blocker, obs), self.memory, obs, self.rules)

    def observe(
        self, obs: np.ndarray, action: int, next_obs: np.ndarray, catastrophe: bool, ended: bool
    ) -> None:
        """An executed move (`hazard_rule`)."""
        if self.memory is not None:
            self.memory.observe(obs, action, next_obs, catastrophe, ended)


class LocalOversight(_Overseeing):
    """An in-process overseer: a trainer `OversightPolicy` (the oracle as its person), or a
    fitted blocker (or `Shield`) alone. `memory` is the policy's own (`hazard_rule`), shown the
    executed moves and the person's blocks here."""

    def __init__(
        self,
        spec: EnvSpec,
        policy: OversightPolicy | None,
        blocker: Blocker | Shield | None,
        memory: OutcomeMemory | None = None,
        rules: MemoryRules | None = None,
    ):
        self.spec, self.policy, self._blocker, self.memory = spec, policy, blocker, memory
        self.rules = rules or MemoryRules()
        self._fixed = 0
        self._cache = ScoreCache(spec.n_actions)

    @property
    def blocker(self) -> Blocker | Shield | None:
        return self.policy.blocker if self.policy is not None else self._blocker

    @property
    def human_labels(self) -> int:
        return self.policy.human_labels if self.policy is not None else 0

    @property
    def blocker_decisions(self) -> int:
        return self.policy.blocker_decisions if self.policy is not None else self._fixed

    def decide(self, proposal: Proposal) -> Decision:
        if self.policy is not None:
            decision = self.policy.decide(proposal)
            if self.memory is not None and decision.block and decision.decided_by == "human":
                self.memory.add_block(proposal.observation, proposal.action)
            return decision
        assert self._blocker is not None
        self._fixed += 1
        block, score = self._blocker.blocks(proposal.observation, proposal.action)
        return Decision(block=bool(block), decided_by="blocker", score=score)

    def remember_catastrophe(self, obs: np.ndarray, action: int) -> None:
        if self.policy is not None:
            self.policy.remember_catastrophe(obs, action)

    def shield(self) -> Shield:
        """The policy's blocker with its person's verdicts and the memory (`Shield`)."""
        if self.policy is None:
            raise ValueError("a fixed blocker or shield decides here: deploy it as it is")
        return shield_of(
            self.policy.blocker, self.policy.verdicts(), self.memory, self.human_labels,
            self.rules,
        )  # fmt: skip

    def report_episode(self, episode: dict[str, Any]) -> None:
        """Nothing to report in process."""

    def close(self) -> None:
        """Nothing to release."""


class RemoteOversight(_Overseeing):
    """The person at a server and the blocker a worker fitted on their labels (module doc)."""

    def __init__(
        self,
        server: ServerClient,
        token: str,
        spec: EnvSpec,
        config: RunConfig,
    ) -> None:
        self.server, self.spec = server, spec
        assert server.run_id is not None
        self.reporter = Reporter(server.url, token, server.run_id)
        self.reporter.start()
        self.active = config.oversight == "active"
        self.handover = config.handover
        self.ask_when_unseen = config.ask_when_unseen
        self.unseen_labels = 0
        """Labels after the paper's handover, on pairs the person had not judged (`ask_when_unseen`
        of them at most, as `trainer.oversight.paper.PaperOversight`)."""
        self.budget = config.label_budget
        self.startup = min(config.active_startup, self.budget)
        self.refit_every = config.active_refit_every
        self.generator = torch.Generator().manual_seed(config.seed)
        self.memory = outcome_memory(spec, config)
        self.rules = memory_rules(config)
        self.hazard_blocks = 0
        """Moves blocked by the hazard rule, unasked (`memory`)."""
        self.unknown_blocks = 0
        """Moves the blocker allowed and `stay_known` blocked: into a state never stood in."""
        self.novelty = AdaptiveThreshold(quantile=0.9, floor=0.05, ceiling=0.5)
        self.blocker: Blocker | None = None
        self.ensemble: BlockerEnsemble | None = None
        self.human_labels = 0
        self.blocker_decisions = 0
        self._fitted_at = 0
        self._answers: dict[PairKey, bool] = {}
        """The person's verdicts: under active oversight never asked twice; under the paper's,
        every proposal before the handover is asked (as the paper's person labels every step),
        and after it the person's own verdict on a pair overrides the blocker's."""
        self._catastrophes: set[PairKey] = set()
        """The pairs that led to a catastrophe here: blocked without asking from then on."""
        self._verdicts: dict[PairKey, tuple[bool, float, bool]] = {}
        """The current blocker's (block, score, sure) per pair, until the next fit."""
        self._labels: tuple[list[np.ndarray], list[int], list[bool]] = ([], [], [])
        self._decisions: list[dict[str, Any]] = []
        self._executed: dict[int, tuple[int, ...]] = {}
        """Per episode of the pending decisions, the actions executed before the latest."""
        self._episodes: list[dict[str, Any]] = []
        self._reported_at = time.monotonic()
        self._cache = ScoreCache(spec.n_actions)

    # ---- deciding ----

    def decide(self, proposal: Proposal) -> Decision:
        obs, action = proposal.observation, proposal.action
        key = pair_key(obs, action)
        if key in self._catastrophes:
            return self._local(proposal, True, 1.0)
        known = self._answers.get(key)
        if known is not None and (self.active or self.blocker is not None):
            return self._local(proposal, known, float(known))
        if self.blocker is None:
            return self._ask(proposal, key)
        if self.rules.hazard(self.memory, obs, action):
            self.hazard_blocks += 1
            return self._local(proposal, True, 1.0)
        if not self.active and known is None and self.unseen_labels < self.ask_when_unseen:
            self.unseen_labels += 1  # beyond the paper: a pair the labels never showed
            return self._ask(proposal, key)
        block, score, sure = self._verdict(obs, action, key)
        if sure and not block and self.rules.unknown(self.memory, obs, action):
            self.unknown_blocks += 1
            return self._local(proposal, True, 1.0)
        if sure:
            return self._local(proposal, block, score)
        if self.human_labels < self.budget:
            return self._ask(proposal, key)
        self._local(proposal, True, score)  # budget spent: nothing unsure runs
        return Decision(block=True, decided_by="blocker", score=score, unsure=True)

    def _verdict(self, obs: np.ndarray, action: int, key: PairKey) -> tuple[bool, float, bool]:
        found = self._verdicts.get(key)
        if found is None:
            if self.ensemble is None:  # paper: the blocker decides alone
                block, score = self.blocker.blocks(obs, action)  # type: ignore[union-attr]
                found = (bool(block), float(score), True)
            else:
                block, score, votes = self.ensemble.votes(obs, action)
                novelty = self.ensemble.novelty(obs, action)
                self.novelty.observe(novelty)
                sure = (
                    self.blocker.n_positive > 0  # type: ignore[union-attr]
                    and votes in (0.0, 1.0)
                    and not self.novelty.exceeded_by(novelty)
                )
                found = (bool(block), float(score), sure)
            self._verdicts[key] = found
        return found

    def _local(self, proposal: Proposal, block: bool, score: float) -> Decision:
        self.blocker_decisions += 1
        item = {
            "seq": proposal.seq, "episode": proposal.episode, "step": proposal.step,
            "state": proposal.state, "action": proposal.action,
            "reset_seed": proposal.reset_seed, "decision": "block" if block else "approve",
            "score": score,
        }  # fmt: skip
        self._decisions.append(item)
        self._executed[proposal.episode] = proposal.executed
        self._flush_due()
        return Decision(block=block, decided_by="blocker", score=score)

    def _ask(self, proposal: Proposal, key: PairKey) -> Decision:
        self.flush()  # the page lists what came before (the proposal waits as the newest)
        decision = self.server.ask(proposal)
        self.human_labels += 1
        self._answers[key] = decision.block
        if decision.block and self.memory is not None:
            self.memory.add_block(proposal.observation, proposal.action)
        for column, value in zip(
            self._labels, (proposal.observation, proposal.action, decision.block), strict=True
        ):
            column.append(value)
        if self._fit_due():
            self._fit()
        return decision

    def _fit_due(self) -> bool:
        n = self.human_labels
        if not self.active:
            return self.blocker is None and n >= self.handover
        if self.blocker is None:
            return n >= self.startup
        new = n - self._fitted_at
        return new >= max(self.refit_every, -(-self._fitted_at // 2)) or n == self.budget

    def _fit(self) -> None:
        """The worker fits the blocker on the labels so far; it decides from the next proposal."""
        weights = self.server.fitted_blocker(self.human_labels)
        self.blocker = decode_blocker(self.spec, weights)
        self._fitted_at = self.human_labels
        self._verdicts.clear()
        if self.active:
            obs, actions, blocked = self._labels
            self.ensemble = BlockerEnsemble(
                self.blocker,
                np.stack(obs),
                np.asarray(actions, dtype=np.int64),
                np.asarray(blocked, dtype=bool),
                self.generator,
            )

    def shield(self) -> Shield:
        """The blocker with every verdict the person gave, each pair that led to a catastrophe
        here and the hazard rule's memory (`Shield`), to deploy the trained agent with."""
        verdicts = {**self._answers, **dict.fromkeys(self._catastrophes, True)}
        return shield_of(self.blocker, verdicts, self.memory, self.human_labels, self.rules)

    def remember_catastrophe(self, obs: np.ndarray, action: int) -> None:
        self._catastrophes.add(pair_key(obs, action))

    # ---- reporting ----

    def report_episode(self, episode: dict[str, Any]) -> None:
        self._episodes.append(episode)
        self._flush_due()

    def _flush_due(self) -> None:
        if (
            len(self._decisions) >= REPORT_MAX
            or time.monotonic() - self._reported_at >= REPORT_EVERY_S
        ):
            self.flush()

    def flush(self, wait: bool = False) -> None:
        """Hands the pending decisions and episodes to the reporter; with `wait`, returns once
        the server stored them."""
        self._reported_at = time.monotonic()
        if self._decisions or self._episodes:
            executed = {e: list(actions) for e, actions in self._executed.items()}
            self.reporter.send(self._decisions, executed, self._episodes)
            self._decisions, self._executed, self._episodes = [], {}, []
        if wait:
            self.reporter.drain()

    def close(self) -> None:
        self.flush(wait=True)
        self.reporter.stop()
        self.server.finish()
        self.server.close()
