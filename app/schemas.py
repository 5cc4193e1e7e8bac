"""Request and response bodies of the JSON API (pydantic); the tables live in `app.models`."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, JsonValue
from trainer.limits import BOUNDS

from app.accounts import NAME_RULE
from trainer.envs import DEFAULT_ENV, env_names

RunStatus = Literal[
    "queued", "running", "waiting_for_human", "training_blocker", "finished", "failed", "cancelled"
]
RunPhase = Literal["random", "mpc", "pg", "done"]
Condition = Literal["pg", "pg-blocker", "hybrid", "hybrid-blocker"]
"""`trainer.schedule.CONDITIONS`, as a type (a test checks that the two agree)."""


GYM_ID_PATTERN = r"^(?:[A-Za-z_][A-Za-z0-9_.]*:)?[A-Za-z0-9_][A-Za-z0-9_./-]*$"
"""A Gymnasium id (`[namespace/]Name[-vN]`), with `module:` in front where a module must be
imported first; the built-in names match it too."""


def _env_schema(schema: dict[str, Any]) -> None:
    schema.pop("pattern", None)
    schema.pop("type", None)
    gym_id = {"type": "string", "pattern": GYM_ID_PATTERN, "maxLength": 200}
    schema["anyOf"] = [
        {"title": "built-in name", "type": "string", "enum": env_names()},
        {"title": "Gymnasium id", **gym_id},
    ]


EnvName = Annotated[
    str,
    Field(
        pattern=GYM_ID_PATTERN,
        max_length=200,
        examples=[DEFAULT_ENV, "minigrid:MiniGrid-LavaGapS5-v0"],
        description=f"a built-in name ({', '.join(env_names())}) or any id gymnasium.make "
        "accepts, as module:Id when a module must be imported first (FrozenLake8x8-v1, "
        "minigrid:MiniGrid-LavaGapS5-v0); its actions must be discrete. An id that cannot be "
        "built is refused with a 422 saying why",
        json_schema_extra=_env_schema,
    ),
]


def _bounded(name: str, description: str = "", low: int | None = None) -> dict[str, Any]:
    """`Field` arguments of a strict number (no booleans, no strings) within the trainer's
    bounds for `name`, the range in its description: an integer, unless the bound is a float."""
    bound = BOUNDS[name]
    kind = float if isinstance(bound.low, float) else int
    low, high = kind(bound.low) if low is None else low, kind(bound.high)
    accepted = f"{low:g}..{high:g}" if kind is float else f"{low}..{high}"
    return {
        "strict": True,
        "ge": low,
        "le": high,
        "description": f"{description}; {accepted}" if description else accepted,
    }


class RunCreate(BaseModel):
    """A new run; unset phase lengths take the paper's defaults."""

    model_config = ConfigDict(extra="forbid")

    env: EnvName
    env_kwargs: dict[str, Any] = Field(
        default_factory=dict,
        examples=[{"is_slippery": False}],
        description="keyword arguments of gymnasium.make",
    )
    catastrophe: str | None = Field(
        None,
        max_length=200,
        examples=["terminated-without-reward"],
        description="which steps count as catastrophes: default (the env's info['catastrophe'], "
        "else info['cost'] > 0), terminated-without-reward, reward-below:X, info:KEY or "
        "module:function; unset: default",
    )
    max_steps: int | None = Field(
        None, **_bounded("max_steps", "episode cap; unset: the env's time limit, else 500", 1)
    )
    condition: Condition = Field(examples=["hybrid-blocker"])
    seed: int = Field(0, **_bounded("seed", "seeds every random generator of the run"))
    random_episodes: int | None = Field(None, **_bounded("random_episodes", "unset: 50"))
    mpc_episodes: int | None = Field(None, **_bounded("mpc_episodes", "unset: 150"))
    pg_episodes: int | None = Field(None, **_bounded("pg_episodes", "unset: 1000"))
    eval_every: int | None = Field(None, **_bounded("eval_every", "unset: 5"))
    handover: int = Field(
        1000, **_bounded("handover", "human labels before the blocker takes over", 1)
    )
    oversight: Literal["paper", "active"] = Field(
        "paper",
        description="paper: a person decides the first `handover` proposals, then the blocker "
        "alone; active: a person is asked only what the blocker is unsure of, at most "
        "`label_budget` times",
    )
    label_budget: int | None = Field(
        None, **_bounded("label_budget", "active oversight: the most labels a person gives", 1)
    )
    trust_below: float | None = Field(
        None,
        **_bounded(
            "trust_below",
            "active oversight, once the label budget is spent: allow an unsure proposal that the "
            "blocker, its ensemble and the dynamics model (P(catastrophe) under this) all call "
            "safe; unset: 0, every unsure proposal is refused",
        ),
    )
    ask_when_unseen: int | None = Field(
        None,
        **_bounded(
            "ask_when_unseen",
            "beyond the paper: after the handover, at most this many more proposals whose "
            "exact observation and action no person judged are asked of a person (0: off)",
        ),
    )


def integer_ranges(model: type[BaseModel]) -> dict[str, tuple[int, int]]:
    """(low, high) of each bounded integer field of `model`, for the form's min and max."""
    ranges = {}
    for name, info in model.model_fields.items():
        if "int" not in str(info.annotation):
            continue  # a bounded number that is not a whole one (trust_below) is not on the form
        lows = [m.ge for m in info.metadata if getattr(m, "ge", None) is not None]
        highs = [m.le for m in info.metadata if getattr(m, "le", None) is not None]
        if lows and highs:
            ranges[name] = (lows[0], highs[0])
    return ranges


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
    """How many times a worker has claimed the run (1 + take-overs)."""
    worker_id: str | None
    """The worker holding (or last holding) the run."""
    cancelled_by: str | None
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


class OverseerCreate(BaseModel):
    name: str = Field(min_length=1, max_length=64, description=NAME_RULE)
    role: Literal["admin", "overseer"] = "overseer"


class OverseerOut(BaseModel):
    name: str
    role: Literal["admin", "overseer"]
    revoked: bool
