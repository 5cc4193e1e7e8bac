"""The JSON API for runs: create, list, read, the proposal waiting for a person, the labels."""

from __future__ import annotations

from fastapi import APIRouter, Response, status

from app import services
from app.deps import OverseerDep, SessionDep, SettingsDep
from app.schemas import ErrorOut, ProposalOut, RunCreate, RunOut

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
        }
    },
)
def create_run(body: RunCreate, settings: SettingsDep, overseer: OverseerDep) -> RunOut:
    """Queues a run; a worker claims it and starts proposing actions."""
    run = services.create_run(settings.database_url, body, created_by=overseer)
    return RunOut.model_validate(run)


@router.get("")
def list_runs(session: SessionDep, overseer: OverseerDep) -> list[RunOut]:
    """Every run, newest first."""
    return [RunOut.model_validate(run) for run in services.list_runs(session)]


@router.get("/{run_id}", responses={404: {"model": ErrorOut}})
def read_run(run_id: int, session: SessionDep, overseer: OverseerDep) -> RunOut:
    return RunOut.model_validate(services.get_run(session, run_id))


@router.get(
    "/{run_id}/proposal",
    responses={
        204: {"description": "no proposal is waiting for a person"},
        404: {"model": ErrorOut},
    },
)
def waiting_proposal(
    run_id: int, session: SessionDep, settings: SettingsDep, overseer: OverseerDep
) -> ProposalOut | None:
    """The proposal waiting for a person's decision, or 204 when none waits; the first answer
    with it marks it shown (the start of the person's time on it)."""
    run = services.get_run(session, run_id)
    proposal = services.waiting_proposal(session, run_id)
    if proposal is None:
        return Response(status_code=status.HTTP_204_NO_CONTENT)  # type: ignore[return-value]
    services.mark_shown(settings.database_url, proposal)
    return services.proposal_out(proposal, services.run_spec(run))


@router.get(
    "/{run_id}/labels.csv",
    response_class=Response,
    responses={200: {"content": {"text/csv": {}}}, 404: {"model": ErrorOut}},
)
def export_labels(run_id: int, session: SessionDep, overseer: OverseerDep) -> Response:
    """Every decision of the run (the person's and the blocker's), in proposal order."""
    run = services.get_run(session, run_id)
    return Response(
        services.labels_csv(session, run),
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="run-{run_id}-labels.csv"'},
    )


@router.get("/{run_id}/episodes", responses={404: {"model": ErrorOut}})
def list_episodes(run_id: int, session: SessionDep, overseer: OverseerDep) -> list[dict]:
    """Per-episode metrics (the trainer's metrics.csv columns)."""
    services.get_run(session, run_id)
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
        }
        for m in services.episode_metrics(session, run_id)
    ]
