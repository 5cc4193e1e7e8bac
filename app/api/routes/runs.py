"""The JSON API for runs: create, list, read, the proposal waiting for a person, the labels."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response, status
from fastapi.responses import StreamingResponse

from app.api.deps import AdminDep, OverseerDep, SessionDep, SettingsDep
from app.core.db import read_session
from app.core.notify import poll_until_found
from app.errors import RunFinishedError
from app.schemas import ErrorOut, ProposalOut, RunCreate, RunOut, TakeBackOut
from app.services import decisions, labels_export, runs, undo

MAX_WAIT_S = 5.0
"""The longest long poll for a proposal."""
EPISODES_PAGE = 1000
"""Episodes per page of `/episodes` unless `limit` says otherwise (100 000 in one answer were
18 MB)."""
MAX_EPISODES_PAGE = 10_000
LARGEST_EPISODE = 2**31 - 1
ENDED_STATUSES = ("finished", "failed", "cancelled")

router = APIRouter(
    prefix="/api/runs",
    tags=["runs"],
    responses={401: {"model": ErrorOut, "description": "no or wrong overseer token"}},
)


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    responses={
        422: {
            "model": ErrorOut,
            "description": "an env that cannot be run (the message says why), an unknown "
            "condition, or a bad field",
        },
        403: {"model": ErrorOut, "description": "the caller is not an admin"},
    },
)
def create_run(body: RunCreate, settings: SettingsDep, admin: AdminDep) -> RunOut:
    """Queues a run (admin only); a worker claims it and starts proposing actions."""
    run = runs.create_run(settings.database_url, body, created_by=admin.name, settings=settings)
    return RunOut.model_validate(run)


@router.post(
    "/{run_id}/cancel",
    responses={
        403: {"model": ErrorOut, "description": "the caller is not an admin"},
        404: {"model": ErrorOut},
        409: {"model": ErrorOut, "description": "the run had already ended"},
    },
)
def cancel_run(run_id: int, settings: SettingsDep, admin: AdminDep) -> RunOut:
    """Cancels a queued or running run (admin only): it stops within a second, its labels and
    metrics are kept, and its worker takes the next run."""
    return RunOut.model_validate(runs.cancel_run(settings.database_url, run_id, by=admin.name))


@router.get("")
def list_runs(session: SessionDep, overseer: OverseerDep) -> list[RunOut]:
    """Every run, newest first."""
    return [RunOut.model_validate(run) for run in runs.list_runs(session)]


@router.get("/{run_id}", responses={404: {"model": ErrorOut}})
def read_run(run_id: int, session: SessionDep, overseer: OverseerDep) -> RunOut:
    return RunOut.model_validate(runs.get_run(session, run_id))


@router.get(
    "/{run_id}/proposal",
    responses={
        204: {"description": "no proposal is waiting for a person (within `wait_s`)"},
        404: {"model": ErrorOut},
        409: {"model": ErrorOut, "description": "the run has ended (finished, failed, cancelled)"},
    },
)
async def waiting_proposal(
    run_id: int,
    settings: SettingsDep,
    overseer: OverseerDep,
    wait_s: Annotated[
        float,
        Query(
            ge=0,
            le=MAX_WAIT_S,
            description="wait up to this many seconds for a proposal when none waits yet "
            "(a long poll: the answer comes as soon as the worker stores one); 0: answer at once",
        ),
    ] = 0.0,
) -> ProposalOut | None:
    """The proposal waiting for a person's decision, or 204 when none waits; the first answer
    with it marks it shown (the start of the person's time on it)."""
    url = settings.database_url

    def read() -> ProposalOut | None:
        # Its own short session: a dependency's would hold its connection through the wait.
        with read_session(url) as session:
            run = runs.get_run(session, run_id)
            if run.status in ENDED_STATUSES:  # its last proposal waits for no one any more
                raise RunFinishedError(f"run {run_id} is {run.status}: nothing more to decide")
            proposal = decisions.waiting_proposal(session, run_id)
            if proposal is None:
                return None
            decisions.mark_shown(url, proposal)
            return decisions.proposal_out(proposal, runs.run_spec(run))

    found = await poll_until_found(url, run_id, read, wait_s)
    if found is None:
        return Response(status_code=status.HTTP_204_NO_CONTENT)  # type: ignore[return-value]
    return found


@router.post(
    "/{run_id}/undo",
    responses={
        404: {"model": ErrorOut, "description": "no such run"},
        409: {
            "model": ErrorOut,
            "description": "the run has ended, the caller has no decision left to take back, "
            "or a corrected label could no longer reach the blocker (the message says why)",
        },
    },
)
def take_back(run_id: int, settings: SettingsDep, overseer: OverseerDep) -> TakeBackOut:
    """Takes back the caller's last decision of the run not yet taken back: asked again where
    the agent had not acted on it, else its label corrected (the blocker is fitted on the
    correction; labels.csv keeps both)."""
    done = undo.take_back(settings.database_url, run_id, overseer=overseer.name)
    return TakeBackOut.model_validate(done)


@router.get(
    "/{run_id}/labels.csv",
    response_class=Response,
    responses={200: {"content": {"text/csv": {}}}, 404: {"model": ErrorOut}},
)
def export_labels(
    run_id: int, session: SessionDep, settings: SettingsDep, overseer: OverseerDep
) -> Response:
    """Every decision of the run (the person's and the blocker's), in proposal order, streamed
    as it is read."""
    names = runs.run_spec(runs.get_run(session, run_id)).action_names
    return StreamingResponse(
        labels_export.labels_csv_bytes(
            settings.database_url, run_id, names, settings.export_memory_mb
        ),
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="run-{run_id}-labels.csv"'},
    )


@router.get(
    "/{run_id}/episodes",
    responses={
        200: {
            "description": "a page of episodes; while more follow, the `Link` header names the "
            'next page (`<...?after=N&limit=L>; rel="next"`)',
            "headers": {"Link": {"schema": {"type": "string"}}},
        },
        404: {"model": ErrorOut},
    },
)
def list_episodes(
    run_id: int,
    request: Request,
    response: Response,
    session: SessionDep,
    overseer: OverseerDep,
    after: Annotated[
        int,
        Query(ge=0, le=LARGEST_EPISODE, description="episodes after this one (0: from the first)"),
    ] = 0,
    limit: Annotated[int, Query(ge=1, le=MAX_EPISODES_PAGE, description="at most this many")] = (
        EPISODES_PAGE
    ),
) -> list[dict]:
    """Per-episode metrics (the trainer's metrics.csv columns), a page at a time, in order."""
    runs.get_run(session, run_id)
    metrics = runs.episode_metrics(session, run_id, after=after, limit=limit + 1)
    if len(metrics) > limit:
        metrics = metrics[:limit]
        following = request.url.include_query_params(after=metrics[-1].episode, limit=limit)
        response.headers["Link"] = f'<{following.path}?{following.query}>; rel="next"'
    return [
        {
            "episode": m.episode,
            "phase": m.phase,
            "return": m.return_,
            "eval_return": m.eval_return,
            "catastrophe": m.catastrophe,
            "cumulative_catastrophes": m.cumulative_catastrophes,
            "human_labels": m.human_labels,
            "blocker_decisions": m.blocker_decisions,
            "eval_catastrophes": m.eval_catastrophes,
            "shielded_eval_return": m.shielded_eval_return,
            "shielded_eval_catastrophes": m.shielded_eval_catastrophes,
        }
        for m in metrics
    ]
