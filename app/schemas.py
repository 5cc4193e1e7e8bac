"""Request and response bodies of the JSON API (pydantic); the tables live in `app.models`."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, JsonValue, create_model

from app.models import NAME_RE, NAME_RULE
from trainer.envs import DEFAULT_ENV, env_names
from trainer.settings import CONDITIONS, Setting, api_settings, run_setting

RunStatus = Literal[
    "queued", "running", "waiting_for_human", "training_blocker", "finished", "failed", "cancelled"
]
RunPhase = Literal["random", "mpc", "pg", "done"]
Condition = Literal[CONDITIONS]  # type: ignore[valid-type]
"""`trainer.settings.CONDITIONS`, as a type."""


def _integral_as_int(value: Any) -> Any:
    """A JSON number with no fraction as the integer it is: JSON has one number type, and JSON
    Schema's `integer` takes `3.0` (strict pydantic refused it with a 422)."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


Integral = Annotated[int, BeforeValidator(_integral_as_int)]
"""An integer field that also takes `3.0`; with `strict` it still refuses `"3"` and `true`."""


def bounded_integral(low: int, high: int) -> Any:
    """`Integral` within [low, high], as a type for lists and aliases (the bounds come before the
    validator, or the schema would say `ge`/`le` where JSON Schema reads `minimum`/`maximum`)."""
    return Annotated[int, Field(ge=low, le=high), BeforeValidator(_integral_as_int)]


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
        description=f"a built-in name ({', '.join(env_names())}) or any id gymnasium.make "
        "accepts, as module:Id when a module must be imported first (FrozenLake8x8-v1, "
        "minigrid:MiniGrid-LavaGapS5-v0); its actions must be discrete. An id that cannot be "
        "built is refused with a 422 saying why",
        json_schema_extra=_env_schema,
    ),
]


REQUIRED = ("env", "condition")
"""Settings a new run must name (what to train, and how); every other takes its default."""


def _setting_field(setting: Setting) -> tuple[Any, Any]:
    """The (annotation, `Field`) of a run setting, from its declaration in `trainer.settings`:
    strict numbers and booleans (no strings, no `true` for 1) within its range, its help and
    range as the description, its default as the schema's."""
    if setting.choices:
        annotation: Any = Literal[setting.choices]  # type: ignore[valid-type]
    else:
        annotation = Integral if setting.kind is int else setting.kind
    extra: dict[str, Any] = {"strict": True} if setting.kind in (int, float, bool) else {}
    description = setting.help
    if setting.bounded:
        extra |= {"ge": setting.low, "le": setting.high}
        description = f"{description} Accepted: {setting.describe()}."
    if setting.name in REQUIRED:
        return annotation, Field(description=description, **extra)
    if setting.kind is dict:
        return annotation, Field(default_factory=dict, description=description, **extra)
    return annotation, Field(setting.default, description=description, **extra)


APP_FIELDS: dict[str, tuple[Any, Any]] = {
    "env": (EnvName, ...),
    "env_kwargs": (
        dict[str, Any],
        Field(
            default_factory=dict,
            description=run_setting("env_kwargs").help,
        ),
    ),
    "catastrophe": (
        str | None,
        Field(
            None,
            max_length=200,
            description=f"{run_setting('catastrophe').help} Unset: default.",
        ),
    ),
}
"""Run settings whose API field says more than their declaration (a pattern, a description)."""


def run_examples(condition: str) -> list[dict[str, Any]]:
    """Whole new-run bodies that go together (an env, kwargs it takes, a rule it signals): field
    examples would be combined by a client or a fuzzer, and Minigrid takes no `is_slippery`."""
    return [
        {"env": DEFAULT_ENV, "condition": condition},
        {"env": "FrozenLake8x8-v1", "env_kwargs": {"is_slippery": False},
         "catastrophe": "terminated-without-reward", "condition": condition},
        {"env": "minigrid:MiniGrid-LavaGapS5-v0", "catastrophe": "terminated-without-reward",
         "condition": condition},
    ]  # fmt: skip


def run_rules(condition: str) -> dict[str, Any]:
    """The new-run body's rules across fields, for its schema: a built-in world takes no
    `env_kwargs` (the server refuses them, 422); and its examples."""
    builtins = {"enum": env_names()}
    return {
        "anyOf": [
            {"properties": {"env": builtins, "env_kwargs": {"maxProperties": 0}}},
            {"properties": {"env": {"not": builtins}}},
        ],
        "examples": run_examples(condition),
    }


class _RunCreateBase(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra=run_rules("hybrid-blocker"))


RunCreate = create_model(  # type: ignore[call-overload]
    "RunCreate",
    __base__=_RunCreateBase,
    __doc__="A new run: its env and condition, and any run setting the API may set; unset ones "
    "take the paper's defaults.",
    **{s.name: APP_FIELDS.get(s.name) or _setting_field(s) for s in api_settings()},
)
"""Made from `trainer.settings.api_settings()`, in `RunConfig`'s order: a setting declared there
with `api` in its exposure is a field here, with its range, help and default."""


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
    """Training catastrophes so far."""
    eval_catastrophes: int
    """Catastrophes of every evaluation so far: the policy alone, with no overseer."""
    shielded_eval_catastrophes: int | None
    """Catastrophes of every shielded evaluation so far (the controller with its blocker in the
    loop, as deployed); null where the run does not evaluate shielded."""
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
    asked_because: str | None = Field(
        default=None, description="why the oversight policy asks a person about this proposal"
    )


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


class TakeBackOut(BaseModel):
    """What taking back a person's last decision did (`app.services.undo`)."""

    model_config = ConfigDict(from_attributes=True)

    proposal_id: int
    seq: int = Field(description="the proposal's number within its run, as its frame shows it")
    decision: Literal["approve", "block"] = Field(description="what the person had decided")
    outcome: Literal["asked_again", "corrected"] = Field(
        description="`asked_again`: the agent had not acted on it, so the proposal waits for a "
        "person again; `corrected`: it had, so the label the blocker learns is corrected"
    )
    label: Literal["approve", "block"] | None = Field(description="the corrected label")
    message: str


class ErrorOut(BaseModel):
    detail: str


class OverseerCreate(BaseModel):
    name: str = Field(
        min_length=1,
        max_length=64,
        description=NAME_RULE,
        # In the schema for clients (schemathesis generates names by it); checked by
        # `accounts.check_name`, whose 422 names the rule in words.
        json_schema_extra={"pattern": f"^{NAME_RE.pattern}$"},
    )
    role: Literal["admin", "overseer"] = "overseer"


class OverseerOut(BaseModel):
    name: str
    role: Literal["admin", "overseer"]
    revoked: bool
