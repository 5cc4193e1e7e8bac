"""The JSON API for external runs: another library's agent, overseen through `OverseenEnv`.

The client registers its run, stores each proposal it cannot decide alone (a person decides it
through the proposals API or the run page), waits for the decision, asks a worker to fit the
blocker on the person's labels, fetches its weights, and reports its own decisions and episodes in
batches.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import anyio
from fastapi import APIRouter, HTTPException, Query, Response, status
from pydantic import BaseModel, ConfigDict, Field

from app.api.deps import AdminDep, OverseerDep, SessionDep, SettingsDep
from app.core.db import read_session
from app.core.notify import poll_until_found
from app.models import NAME_RE
from app.schemas import ErrorOut, Integral, RunCreate, RunOut, bounded_integral, run_rules
from app.services import external, runs

MAX_WAIT_S = 5.0
INT32 = 2**31 - 1
Count = bounded_integral(0, INT32)
Action = bounded_integral(0, 1 << 20)
SEED_LIMIT = 2**53 - 1
"""The largest reset seed: every integer up to it is a JSON number exactly (a 63-bit bound was
rounded past by a client's float; the client draws its seeds below 2**31)."""
MAX_ITEMS = 250
"""Items per list of a report: the most fit the server's 64 KiB body limit (one more may not, and
then the answer is 413, not 422)."""
MAX_EXECUTED = 1000
"""Actions executed before one proposal that the server stores (one more exceeds the limit)."""
MAX_EPISODES = 16
"""Episodes' executed actions per report: 17 of the longest exceed the limit."""
Real = Annotated[float, Field(allow_inf_nan=False, ge=-1e300, le=1e300)]

router = APIRouter(
    prefix="/api/external",
    tags=["external"],
    responses={401: {"model": ErrorOut, "description": "no or wrong overseer token"}},
)


class ExternalRunCreate(RunCreate):  # type: ignore[misc,valid-type]
    """An external run: the env the client steps (its id and kwargs, so the server can draw its
    frames and rebuild its situations), its catastrophe rule and its oversight settings."""

    model_config = ConfigDict(json_schema_extra=run_rules("pg-blocker"))

    name: str = Field("external", pattern=NAME_RE.pattern, description="what the run list shows")
    condition: Literal["pg-blocker"] = "pg-blocker"


class StepIn(BaseModel):
    """Where a proposal was made: enough to rebuild it (`reset_seed`, `executed`)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    seq: Count
    episode: Count
    step: Count
    state: Any = None
    action: Action
    reset_seed: Integral = Field(ge=0, le=SEED_LIMIT)
    executed: list[Action] = Field(max_length=MAX_EXECUTED)


class BlockerDecisionIn(StepIn):
    """A blocker's decision; its `executed` comes once per episode in the report (`executed`)."""

    executed: list[Action] = Field(default_factory=list, max_length=0)
    decision: Literal["approve", "block"]
    score: float | None = Field(None, ge=0.0, le=1.0, allow_inf_nan=False)


class ExecutedIn(BaseModel):
    """An episode's actions executed before its latest decision in the report."""

    model_config = ConfigDict(extra="forbid", strict=True)

    episode: Count
    executed: list[Action] = Field(max_length=MAX_EXECUTED)


class EpisodeIn(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    episode: Integral = Field(ge=1, le=INT32)
    return_: Real = Field(alias="return")
    length: Count
    catastrophes: Count
    cumulative_catastrophes: Count
    eval_return: Real | None = None


class ReportIn(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    decisions: list[BlockerDecisionIn] = Field(default_factory=list, max_length=MAX_ITEMS)
    executed: list[ExecutedIn] = Field(default_factory=list, max_length=MAX_EPISODES)
    episodes: list[EpisodeIn] = Field(default_factory=list, max_length=MAX_ITEMS)


class ProposalIdOut(BaseModel):
    id: int
    decision: str | None = None
    overseer: str | None = None


class FitIn(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    labels: Integral = Field(ge=1, le=INT32)


NOT_FOUND = {404: {"model": ErrorOut, "description": "no such external run"}}
ENDED = {409: {"model": ErrorOut, "description": "the run has ended (cancelled from its page)"}}


@router.post(
    "/runs",
    status_code=status.HTTP_201_CREATED,
    responses={
        422: {"model": ErrorOut, "description": "an env that cannot be run, or a bad field"},
        403: {"model": ErrorOut, "description": "the caller is not an admin"},
    },
)
def create_run(body: ExternalRunCreate, settings: SettingsDep, admin: AdminDep) -> RunOut:
    """Registers an external run (admin only): it shows in the run list at once, running."""
    config = runs.build_config(RunCreate(**body.model_dump(exclude={"name"})), settings)
    run = external.create_external_run(
        settings.database_url, config.to_dict(), name=body.name, created_by=admin.name
    )
    return RunOut.model_validate(run)


WaitS = Annotated[
    float,
    Query(
        ge=0,
        le=MAX_WAIT_S,
        description="wait up to this many seconds for a person's decision (a long poll); 0: "
        "answer at once",
    ),
]


@router.post(
    "/runs/{run_id}/proposals", status_code=status.HTTP_201_CREATED, responses=NOT_FOUND | ENDED
)
async def store_proposal(
    run_id: int, body: StepIn, settings: SettingsDep, overseer: OverseerDep, wait_s: WaitS = 0.0
) -> ProposalIdOut:
    """Stores a proposal for a person to decide; the same one posted again is the same proposal.
    With `wait_s`, answers once a person decided it or `wait_s` passed (its `decision` null then):
    one request where a store and a long poll of its decision took two."""
    url = settings.database_url
    proposal_id, decision = await anyio.to_thread.run_sync(
        external.store_proposal, url, run_id, body.model_dump()
    )
    if decision is None and wait_s > 0:
        return await _decision_within(url, run_id, proposal_id, wait_s) or ProposalIdOut(
            id=proposal_id
        )
    return ProposalIdOut(
        id=proposal_id,
        decision=decision.decision if decision else None,
        overseer=decision.overseer if decision else None,
    )


async def _decision_within(
    url: str, run_id: int, proposal_id: int, wait_s: float
) -> ProposalIdOut | None:
    """The proposal's decision as soon as it is stored, or None after `wait_s`."""

    def read() -> ProposalIdOut | None:
        with read_session(url) as session:
            return _decision_out(proposal_id, external.decision_of(session, proposal_id)[1])

    return await poll_until_found(url, run_id, read, wait_s)


def _decision_out(
    proposal_id: int, decision: tuple[str, str | None] | None
) -> ProposalIdOut | None:
    """A stored (decision, overseer) as the API answers it; None while undecided."""
    if decision is None:
        return None
    return ProposalIdOut(id=proposal_id, decision=decision[0], overseer=decision[1])


@router.get(
    "/proposals/{proposal_id}/decision",
    responses={204: {"description": "not decided within `wait_s`"}, **NOT_FOUND},
)
async def wait_decision(
    proposal_id: int, settings: SettingsDep, overseer: OverseerDep, wait_s: WaitS = 0.0
) -> ProposalIdOut | None:
    """The person's decision on a proposal, waiting up to `wait_s` for it (a long poll)."""
    url = settings.database_url

    def first_look() -> tuple[int, ProposalIdOut | None]:
        with read_session(url) as session:
            run_id, decision = external.decision_of(session, proposal_id)
        return run_id, _decision_out(proposal_id, decision)

    # 404 first; the run is whose signal to wait on, and a decided proposal is answered at once.
    run_id, found = await anyio.to_thread.run_sync(first_look)
    if found is None:
        found = await _decision_within(url, run_id, proposal_id, wait_s)
    if found is None:
        return Response(status_code=status.HTTP_204_NO_CONTENT)  # type: ignore[return-value]
    return found


@router.post(
    "/runs/{run_id}/report",
    status_code=status.HTTP_204_NO_CONTENT,
    responses=NOT_FOUND | ENDED | {422: {"model": ErrorOut, "description": "a malformed batch"}},
)
def report(run_id: int, body: ReportIn, settings: SettingsDep, overseer: OverseerDep) -> None:
    """Stores a batch of the client's blocker decisions and finished episodes (idempotent)."""
    prefixes = {e.episode: e.executed for e in body.executed}
    short = [d.seq for d in body.decisions if len(prefixes.get(d.episode, [])) < d.step]
    if short:
        raise HTTPException(
            status.HTTP_422_UNPROCESSABLE_CONTENT,
            f"decisions {short[:5]} come without their episode's executed actions "
            "(`executed`: at least `step` of them)",
        )
    decisions = [
        {**d.model_dump(), "executed": prefixes.get(d.episode, [])[: d.step]}
        for d in body.decisions
    ]
    external.store_report(
        settings.database_url,
        run_id,
        decisions,
        [e.model_dump(by_alias=True) for e in body.episodes],
    )


@router.post(
    "/runs/{run_id}/fit", status_code=status.HTTP_202_ACCEPTED, responses=NOT_FOUND | ENDED
)
def request_fit(run_id: int, body: FitIn, settings: SettingsDep, overseer: OverseerDep) -> dict:
    """Asks a worker to fit the blocker on the run's first `labels` human labels."""
    fit = external.request_fit(settings.database_url, run_id, body.labels)
    return {"run_id": run_id, "labels": fit.labels}


@router.get(
    "/runs/{run_id}/blocker",
    response_class=Response,
    responses={
        200: {"content": {"application/octet-stream": {}}},
        204: {"description": "not fitted yet"},
        **NOT_FOUND,
        409: {"model": ErrorOut, "description": "the run failed: its fit raised (the error)"},
    },
)
def blocker_weights(
    run_id: int,
    session: SessionDep,
    overseer: OverseerDep,
    labels: Annotated[int, Query(ge=1, le=INT32)],
) -> Response:
    """The weights of the blocker fitted on `labels` labels (`app.client.weights`)."""
    weights = external.fitted_weights(session, run_id, labels)
    if weights is None:
        return Response(status_code=status.HTTP_204_NO_CONTENT)
    return Response(weights, media_type="application/octet-stream")


@router.post("/runs/{run_id}/finish", responses=NOT_FOUND | ENDED)
def finish(run_id: int, settings: SettingsDep, overseer: OverseerDep) -> RunOut:
    """Ends the run (the client's env was closed)."""
    return RunOut.model_validate(external.finish_external_run(settings.database_url, run_id))
