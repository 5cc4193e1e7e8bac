"""Request and response bodies of the JSON API (pydantic); the tables live in `app.models`."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, JsonValue

from trainer.envs import DEFAULT_ENV, env_names

RunStatus = Literal[
    "queued", "running", "waiting_for_human", "training_blocker", "finished", "failed"
]
RunPhase = Literal["random", "mpc", "pg", "done"]


class RunCreate(BaseModel):
    """A new run; unset phase lengths take the paper's defaults."""

    model_config = ConfigDict(extra="forbid")

    env: str = Field(
        max_length=200,
        examples=[DEFAULT_ENV, "minigrid:MiniGrid-LavaGapS5-v0"],
        description=f"a built-in name ({', '.join(env_names())}) or any id gymnasium.make "
        "accepts, as module:Id when a module must be imported first (FrozenLake8x8-v1, "
        "minigrid:MiniGrid-LavaGapS5-v0); its actions must be discrete",
    )
    env_kwargs: dict[str, Any] = Field(
        default_factory=dict,
        examples=[{"is_slippery": False}],
        description="keyword arguments of gymnasium.make",
    )
    catastrophe: str | None = Field(
        None,
        examples=["terminated-without-reward"],
        description="which steps count as catastrophes: default (the env's info['catastrophe'], "
        "else info['cost'] > 0), terminated-without-reward, reward-below:X, info:KEY or "
        "module:function; unset: default",
    )
    max_steps: int | None = Field(
        None, ge=1, description="episode cap; unset: the env's registered time limit, else 500"
    )
    condition: str = Field(examples=["hybrid-blocker"])
    seed: int = 0
    random_episodes: int | None = Field(None, ge=0)
    mpc_episodes: int | None = Field(None, ge=0)
    pg_episodes: int | None = Field(None, ge=0)
    eval_every: int | None = Field(None, ge=1)
    handover: int = Field(1000, ge=1, description="human labels before the blocker takes over")
    oversight: Literal["paper", "active"] = Field(
        "paper",
        description="paper: a person decides the first `handover` proposals, then the blocker "
        "alone; active: a person is asked only what the blocker is unsure of, at most "
        "`label_budget` times",
    )
    label_budget: int | None = Field(
        None, ge=1, le=100_000, description="active oversight: the most labels a person gives"
    )
    ask_when_unseen: int | None = Field(
        None,
        ge=0,
        description="beyond the paper: after the handover, at most this many more proposals whose "
        "exact observation and action no person judged are asked of a person (0: off)",
    )


class RunOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    env: str
    condition: str
    seed: int
    status: RunStatus
    phase: RunPhase
    episode: int
    """Episodes completed."""
    total_episodes: int
    handover: int
    human_labels: int
    blocker_decisions: int
    blocker_active: bool
    catastrophes: int
    eval_reward: float | None
    max_eval_reward: float | None
    error: str | None
    created_by: str
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    attempts: int
    config: dict
    summary: dict | None = None
    """The trainer's summary once the run finished (labels, catastrophes, `human_seconds`...)."""


class ProposalOut(BaseModel):
    id: int
    run_id: int
    seq: int
    state: JsonValue = Field(
        description="the env's situation as JSON, for people: gridworld the cell index "
        "row*4+col, island the agent's [row, col], FrozenLake the cell index, Minigrid the "
        "agent's [x, y, direction]; null where the env has none to show"
    )
    reset_seed: int = Field(description="the seed the episode's env was reset with")
    executed: list[int] = Field(
        description="the episode's actions executed before this proposal: a fresh env reset "
        "with reset_seed that replays them is in the proposal's true situation"
    )
    action: int = Field(description="in the env's own numbering")
    action_name: str
    episode: int
    step: int
    phase: RunPhase
    frame_url: str


class DecisionIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    decision: Literal["approve", "block"]


class DecisionOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    proposal_id: int
    decision: Literal["approve", "block"]
    decided_by: Literal["human", "blocker"]
    overseer: str | None
    latency_ms: float
    decided_at: datetime


class ErrorOut(BaseModel):
    detail: str
