"""The JSON API for proposals: a person's decision, and the frame a person looks at."""

from __future__ import annotations

import anyio
from fastapi import APIRouter, HTTPException, Request, Response

from app.api.deps import BearerDep, OverseerDep, SettingsDep, identify_caller
from app.core.db import read_session
from app.live.page import frame_args
from app.live.renderer import RenderError
from app.schemas import DecisionIn, DecisionOut, ErrorOut
from app.services import decisions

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
    responses={
        200: {"content": {"image/png": {}}},
        404: {"model": ErrorOut},
        503: {"model": ErrorOut, "description": "drawing went past the time or memory limit"},
    },
)
async def frame(
    proposal_id: int, request: Request, settings: SettingsDep, credentials: BearerDep
) -> Response:
    """The env's frame with the proposed action drawn on it, and its verdict once decided
    (drawn in a render process, under the server's time and memory limits)."""

    # One thread for the sign-in check, the read and the drawing: the frame is on the way
    # from a person's key to the next decision, and each dependency run in the thread pool
    # was one more hop (17 ms from the request to this route at load 9).
    def draw() -> tuple[bytes, bool]:
        with read_session(settings.database_url) as session:
            identify_caller(request, settings, session, credentials)
            proposal = decisions.get_proposal(session, proposal_id)
            decision = proposal.decision
            args = frame_args(proposal.run, proposal, decision)
        try:
            return request.app.state.renderer.frame(*args), decision is not None
        except RenderError as exc:
            raise HTTPException(503, f"frame {proposal_id} could not be drawn: {exc}") from None

    png, decided = await anyio.to_thread.run_sync(draw)
    # Undecided frames change once decided; decided ones never do (the URL names the verdict).
    cache = "private, max-age=86400, immutable" if decided else "no-store"
    return Response(png, media_type="image/png", headers={"Cache-Control": cache})
