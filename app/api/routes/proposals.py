"""The JSON API for proposals: a person's decision, and the frame a person looks at."""

from __future__ import annotations

from fastapi import APIRouter, Response

from app.api.deps import OverseerDep, SessionDep, SettingsDep
from app.live.frames import frame_png
from app.schemas import DecisionIn, DecisionOut, ErrorOut
from app.services import decisions, runs

router = APIRouter(
    prefix="/api/proposals",
    tags=["proposals"],
    responses={401: {"model": ErrorOut, "description": "no or wrong overseer token"}},
)


@router.post(
    "/{proposal_id}/decision",
    responses={
        404: {"model": ErrorOut, "description": "no such proposal"},
        409: {
            "model": ErrorOut,
            "description": "the proposal was already decided (the message says by whom), its "
            "run has ended, or no person was ever shown it (a page or `GET "
            "/api/runs/{run_id}/proposal` serves it)",
        },
        422: {"model": ErrorOut, "description": "malformed body"},
    },
)
def decide(
    proposal_id: int, body: DecisionIn, settings: SettingsDep, overseer: OverseerDep
) -> DecisionOut:
    """Approves or blocks a proposal that was served to a person (by a run page or `GET
    /api/runs/{run_id}/proposal`); the decision is stored before this answers."""
    row = decisions.decide(
        settings.database_url, proposal_id, decision=body.decision, overseer=overseer.name
    )
    return DecisionOut.model_validate(row)


@router.get(
    "/{proposal_id}/frame.png",
    response_class=Response,
    responses={200: {"content": {"image/png": {}}}, 404: {"model": ErrorOut}},
)
def frame(proposal_id: int, session: SessionDep, overseer: OverseerDep) -> Response:
    """The env's frame with the proposed action drawn on it, and its verdict once decided."""
    proposal = decisions.get_proposal(session, proposal_id)
    decision = proposal.decision
    png = frame_png(
        runs.run_spec(proposal.run),
        proposal.reset_seed,
        proposal.executed,
        proposal.action,
        decisions.verdict_key(decision),
        decision.decided_by if decision else None,
        decision.score if decision else None,
        decision.overseer if decision else None,
    )
    # Undecided frames change once decided; decided ones never do (the URL names the verdict).
    cache = "private, max-age=86400, immutable" if decision else "no-store"
    return Response(png, media_type="image/png", headers={"Cache-Control": cache})
