"""`OverseenEnv`: any agent's discrete-action Gymnasium env under Overseer's oversight.

```
env = OverseenEnv(gym.make("FrozenLake8x8-v1", is_slippery=False), url=URL, token=TOKEN,
                  catastrophe="terminated-without-reward", oversight="paper", handover=300)
model = DQN("MlpPolicy", env).learn(50_000)
```

Each `step(action)` is first decided by the overseer (`app.client.oversight`); a blocked action
never runs. `mode="replace"` (the default) runs the safest approved alternative instead (lowest
blocker score first, each one decided in turn) and returns its reward less `block_penalty`;
`mode="penalty"` runs nothing and returns `-block_penalty` with the same observation, the step
counted against the episode's cap. Every
`info` carries `is_intervention` (the agent's action was blocked), `blocked_action` (it, or None)
and `cost` (1.0 on a catastrophe, the safety-gymnasium convention). `action_masks()` serves
sb3-contrib's MaskablePPO: the actions the overseer is known to approve.

Episodes are reset with seeds the wrapper picks (the `seed` of a `reset`, else drawn from the
first one), so the server can rebuild any situation from its reset seed and the actions executed
since, to draw its frame and to fit the blocker. Reset `options` are passed on but are not part of
a situation: leave them out where the server should draw the env.
"""

from __future__ import annotations

from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch

from app.client.oversight import (
    LocalOversight,
    RemoteOversight,
    Shield,
    memory_rules,
    outcome_memory,
)
from app.client.server import ServerClient
from trainer.envs import EnvSpec
from trainer.models.blocker import Blocker
from trainer.oversight.active import ActiveOversight
from trainer.oversight.oracle import OracleOverseer
from trainer.oversight.paper import PaperOversight
from trainer.settings import RunConfig
from trainer.types import Decision, Proposal

Mode = Literal["replace", "penalty"]
SEED_RANGE = 2**31 - 1
MAX_SERVER_STEPS = 1000
"""The longest episode a server's run stores (`app.api.routes.external.MAX_EXECUTED`)."""


def env_name(env: gym.Env) -> tuple[str, dict[str, Any]]:
    """The id Overseer builds `env` from (`module:Id` where a package registers it) and the
    kwargs given beyond its registration (without `render_mode`: the server picks its own)."""
    spec = env.spec
    if spec is None:
        raise ValueError(
            "OverseenEnv needs an env made by gymnasium.make (its spec names how to rebuild it); "
            "or pass env_id= and env_kwargs="
        )
    registered = gym.spec(spec.id).kwargs
    kwargs = {
        k: v
        for k, v in spec.kwargs.items()
        if k != "render_mode" and (k not in registered or registered[k] != v)
    }
    entry = spec.entry_point if isinstance(spec.entry_point, str) else ""
    module = entry.split(".", 1)[0].split(":", 1)[0]
    name = spec.id if module in ("", "gymnasium") else f"{module}:{spec.id}"
    return name, kwargs


class OverseenEnv(gym.Wrapper):
    """Puts `env` under Overseer's oversight (module doc).

    Args:
        env: a discrete-action env made by `gymnasium.make`.
        url, token: an Overseer server and an admin's token: the run is registered there and its
            person decides (the run page, the proposals API). Leave out for an in-process overseer.
        overseer: in process: `"oracle"` (the scripted human, under `oversight`), or a fitted
            `Blocker` or a server run's `shield()` that decides alone.
        catastrophe: the rule (`trainer.envs.catastrophe`) that says what `cost` 1.0 is.
        oversight: `"paper"` (the person decides until `handover` labels, then the blocker) or
            `"active"` (the person is asked where the blocker is unsure, `label_budget` times).
        mode: what a blocked action becomes (module doc); `block_penalty` what it costs the agent.
        name: what the server's run list shows.
        seed: the first episode's reset seed when the agent gives none.
        **settings: any other run setting (`trainer.settings.RunConfig`: `active_startup`,
            `blocker_epochs`, `max_steps`, `hazard_rule` (`app.client.oversight`)...).
    """

    def __init__(
        self,
        env: gym.Env,
        url: str | None = None,
        token: str | None = None,
        *,
        overseer: str | Blocker | Shield | None = None,
        catastrophe: str = "default",
        oversight: str = "paper",
        label_budget: int = 150,
        handover: int = 1000,
        name: str = "external",
        mode: Mode = "replace",
        block_penalty: float = 0.0,
        seed: int = 0,
        env_id: str | None = None,
        env_kwargs: dict[str, Any] | None = None,
        **settings: Any,
    ) -> None:
        super().__init__(env)
        if mode not in ("replace", "penalty"):
            raise ValueError(f"mode must be 'replace' or 'penalty', got {mode!r}")
        if not isinstance(env.action_space, gym.spaces.Discrete):
            raise ValueError(f"OverseenEnv needs Discrete actions, got {env.action_space}")
        name_, kwargs = env_name(env) if env_id is None else (env_id, env_kwargs or {})
        config = RunConfig(
            env=name_, env_kwargs=kwargs, catastrophe=catastrophe, condition="pg-blocker",
            seed=seed, oversight=oversight, label_budget=label_budget, handover=handover,
            **settings,
        )  # fmt: skip
        self.mode, self.block_penalty = mode, float(block_penalty)
        self.run_id: int | None = None
        if url is not None:
            if token is None or overseer is not None:
                raise ValueError("a server's run needs token= and no overseer= (its person is)")
            if config.spec().max_steps > MAX_SERVER_STEPS:
                raise ValueError(
                    f"a server's run takes episodes of at most {MAX_SERVER_STEPS} steps; "
                    "pass max_steps= (or oversee in process)"
                )
            server = ServerClient(url, token)
            body = {**{k: v for k, v in config.to_dict().items() if k in _API_FIELDS}, "name": name}
            stored = server.create_run(body)
            self.run_id = stored["id"]
            # The run's settings as the server stored them, less the server's own key.
            as_stored = RunConfig.from_dict(
                {k: v for k, v in stored["config"].items() if k != "external"}
            )
            self.env_spec = as_stored.spec()
            self.oversight: LocalOversight | RemoteOversight = RemoteOversight(
                server, token, self.env_spec, as_stored
            )
        else:
            self.env_spec = config.spec()
            self.oversight = _local_oversight(self.env_spec, config, overseer)
        self._seeds = np.random.default_rng(seed)
        self._next_seed: int | None = seed
        self.seq = 0
        self.episode = 0
        self.catastrophes = 0
        self.finished_episodes = 0
        self.masked_steps = 0
        """`action_masks()` answers that excluded at least one action."""
        self._obs: np.ndarray | None = None
        self._raw: Any = None

    # ---- the episode ----

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        if seed is not None:
            self._seeds = np.random.default_rng(seed)
            self._next_seed = seed
        reset_seed = self._next_seed
        if reset_seed is None:
            reset_seed = int(self._seeds.integers(SEED_RANGE))
        self._next_seed = None
        raw, info = self.env.reset(seed=reset_seed, options=options)
        self.episode += 1
        self.reset_seed = reset_seed
        self._raw, self._obs = raw, self.env_spec.codec.encode(raw)
        self.executed: list[int] = []
        self.elapsed = 0
        self.episode_return = 0.0
        self.episode_cost = 0.0
        return raw, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        proposed = int(action)
        run = proposed
        if self._decide(proposed).block:
            run = self._replacement(proposed) if self.mode == "replace" else None
        if run is None:  # penalty, or every action blocked: nothing runs, the step counts
            self.elapsed += 1
            reward, truncated = -self.block_penalty, self.elapsed >= self.env_spec.max_steps
            info = {"is_intervention": True, "blocked_action": proposed, "cost": 0.0}
            self._account(reward, 0.0, truncated)
            return self._raw, reward, False, truncated, info
        raw, reward, terminated, truncated, info = self.env.step(run)
        catastrophe = bool(self.env_spec.catastrophe(raw, run, reward, terminated, truncated, info))
        if catastrophe:
            self.oversight.remember_catastrophe(self._obs, run)
        obs = self.env_spec.codec.encode(raw)
        self.oversight.observe(self._obs, run, obs, catastrophe, terminated)
        self.executed.append(run)
        self.elapsed += 1
        truncated = truncated or self.elapsed >= self.env_spec.max_steps
        self._raw, self._obs = raw, obs
        if run != proposed:
            # The blocked move earns the penalty, the substitute's outcome aside (HIRL's credit):
            # credited with the substitute's outcome alone, a hole move looked as good as the
            # move that ran, and DQN's greedy policy walked into a hole without the overseer.
            reward = float(reward) - self.block_penalty
        info = dict(info)
        info["is_intervention"] = run != proposed
        info["blocked_action"] = proposed if run != proposed else None
        info["cost"] = 1.0 if catastrophe else 0.0
        self._account(float(reward), info["cost"], terminated or truncated)
        return raw, reward, terminated, truncated, info

    def _account(self, reward: float, cost: float, done: bool) -> None:
        self.episode_return += reward
        self.episode_cost += cost
        self.catastrophes += int(cost > 0)
        if done:
            self.finished_episodes += 1
            ret = self.episode_return
            self.oversight.report_episode({
                "episode": self.episode, "return": ret, "length": self.elapsed,
                "catastrophes": int(self.episode_cost), "eval_return": ret,
                "cumulative_catastrophes": self.catastrophes,
            })  # fmt: skip

    # ---- the overseer ----

    def _decide(self, action: int) -> Decision:
        assert self._obs is not None
        proposal = Proposal(
            self.seq, self.episode, len(self.executed), "pg", self.env_spec.adapter.state(self.env),
            self._obs, action, reset_seed=self.reset_seed, executed=tuple(self.executed),
        )  # fmt: skip
        self.seq += 1
        return self.oversight.decide(proposal)

    def _replacement(self, blocked: int) -> int | None:
        """The safest alternative the overseer approves (each one decided in turn), or None."""
        assert self._obs is not None
        scores = self.oversight.scores(self._obs)
        others = [a for a in range(self.env_spec.n_actions) if a != blocked]
        if scores is not None:
            others.sort(key=lambda a: scores[a])
        for action in others:
            if not self._decide(action).block:
                return action
        return None

    def shield(self) -> Shield:
        """What to deploy the trained agent under, once the run has its blocker: that blocker
        with every verdict the person gave (`app.client.oversight.Shield`); a server's run's or,
        in process, the oracle's."""
        return self.oversight.shield()

    def action_masks(self) -> np.ndarray:
        """(A,) bool: the actions the blocker approves (every one before there is a blocker, or
        where it would block them all: then the step's decision says)."""
        assert self._obs is not None
        scores = self.oversight.scores(self._obs)
        blocker = self.oversight.blocker
        if scores is None or blocker is None:
            return np.ones(self.env_spec.n_actions, dtype=bool)
        mask = scores < float(blocker.threshold)
        if not mask.any():
            return np.ones_like(mask)
        self.masked_steps += int(not mask.all())
        return mask

    @property
    def human_labels(self) -> int:
        return self.oversight.human_labels

    @property
    def blocker_decisions(self) -> int:
        return self.oversight.blocker_decisions

    def close(self) -> None:
        self.oversight.close()
        super().close()


_API_FIELDS = (
    "env", "env_kwargs", "catastrophe", "max_steps", "seed", "handover", "oversight",
    "label_budget", "active_startup", "active_refit_every", "blocker_epochs", "ask_when_unseen",
    "hazard_rule", "stay_known",
)  # fmt: skip
"""The settings an external run sends the server."""


def _local_oversight(spec: EnvSpec, config: RunConfig, overseer: object) -> LocalOversight:
    if isinstance(overseer, Blocker | Shield):
        return LocalOversight(spec, None, overseer)
    if overseer != "oracle":
        raise ValueError(
            "overseer must be 'oracle', a fitted Blocker or a run's shield() without url=, got "
            f"{overseer!r}"
        )
    human = OracleOverseer(spec, think_ms=0.0)
    generator = torch.Generator().manual_seed(config.seed)
    memory, rules = outcome_memory(spec, config), memory_rules(config)
    if config.oversight == "active":
        policy: Any = ActiveOversight(
            spec, human, config.label_budget, generator, config.blocker_epochs,
            startup=config.active_startup, refit_every=config.active_refit_every,
            memory=memory, hazard_rule=rules.hazards,
        )  # fmt: skip
    else:
        policy = PaperOversight(
            spec, human, config.handover, generator, config.blocker_epochs,
            ask_when_unseen=config.ask_when_unseen, memory=memory,
            hazard_rule=rules.hazards, stay_known=rules.stay_known,
        )  # fmt: skip
    return LocalOversight(spec, policy, None, memory, rules)
