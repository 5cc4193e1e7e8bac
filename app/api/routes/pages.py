"""The HTML pages: the run list with its start form, a run's live page, the decide form, and the
comparison of several runs.

Each URL serves the whole page, or only its partial when htmx asks (`HX-Request`).
"""

from __future__ import annotations

import json
from typing import Annotated, Literal

import anyio
from fastapi import APIRouter, Form, HTTPException, Request, status
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from pydantic import ValidationError
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.api.deps import PageSessionDep, SessionDep, SettingsDep, check_csrf, require_admin
from app.core.db import read_session
from app.core.templating import templates
from app.errors import (
    AlreadyDecidedError,
    NothingToTakeBackError,
    NotShownError,
    RunFinishedError,
)
from app.live import compare, frames, page
from app.models import OverseerSession, ProposalRow
from app.schemas import RunCreate
from app.services import decisions, runs, undo
from app.services.accounts import Identity
from app.settings import Settings
from trainer.envs import env_names
from trainer.errors import OverseerError
from trainer.settings import CONDITIONS, OVERSIGHTS, exposed

router = APIRouter(tags=["pages"], include_in_schema=False)


def _is_htmx(request: Request) -> bool:
    return request.headers.get("HX-Request") == "true"


FORM_SETTINGS = {s.name: s for s in exposed("form")}
"""The run settings the start form offers, with their range (each input's min and max) and
help (its title), from their declaration in `trainer.settings`."""

ENV_EXAMPLES = ("minigrid:MiniGrid-LavaGapS5-v0", "FrozenLake8x8-v1", "CliffWalking-v1")
"""Gymnasium ids the env field suggests beside the built-ins (any other id is accepted too)."""


def _form_defaults() -> dict[str, object]:
    defaults: dict[str, object] = {name: s.default for name, s in FORM_SETTINGS.items()}
    return defaults | {
        # Empty: {}, the default catastrophe rule, the env's own time limit.
        "env_kwargs": "",
        "catastrophe": "",
        "max_steps": "",
        # The form asks the person less by default; the API and the CLI keep the paper's.
        "oversight": "active",
    }


PHASE_FIELDS = ("random_episodes", "mpc_episodes", "pg_episodes", "handover", "ask_when_unseen")
"""The fields of the form's folded "Phase lengths and handover" section."""


SAFETY_FIELDS = (
    "substitute", "plan_around_blocks", "skip_noops", "hazard_rule", "danger_signs", "stay_known",
    "mask_blocks", "rank_blocks", "shielded_eval", "pace", "pace_episodes", "ask_recurring",
    "trust_record",
)  # fmt: skip
"""The fields of the form's folded "Safe and useful" section."""


def _open_section(
    fields: tuple[str, ...], typed: dict[str, object], error_fields: list[str]
) -> bool:
    """After a refusal a folded section opens where it holds the refused field or a value
    other than its default, so nothing typed is out of sight."""
    defaults = _form_defaults()
    return any(
        name in error_fields or str(typed.get(name, defaults[name])) != str(defaults[name])
        for name in fields
    )


def _runs_page(
    request: Request,
    session: SessionDep,
    me: PageSessionDep,
    typed: dict[str, object] | None = None,
    error: str | None = None,
    error_fields: list[str] | None = None,
) -> Response:
    """The run list with its start form, filled with what was typed and the refusal, if any
    (`error_fields`: the fields it names, the first focused)."""
    error_fields = [n for n in error_fields or [] if n in FORM_SETTINGS]
    return templates.TemplateResponse(
        request,
        "runs.html",
        {
            "runs": runs.list_runs(session),
            "envs": [*env_names(), *ENV_EXAMPLES],
            "conditions": CONDITIONS,
            "settings": FORM_SETTINGS,
            "oversights": OVERSIGHTS,
            "form": {**_form_defaults(), **(typed or {})},
            "error": error,
            "error_fields": error_fields,
            "open_phases": error is not None
            and _open_section(PHASE_FIELDS, typed or {}, error_fields),
            "open_safety": error is not None
            and _open_section(SAFETY_FIELDS, typed or {}, error_fields),
            "overseer": me.overseer,
            "is_admin": me.role == "admin",
            "csrf_token": me.csrf_token,
        },
        status_code=status.HTTP_200_OK if error is None else status.HTTP_422_UNPROCESSABLE_CONTENT,
    )


def _parsed(given: dict[str, str]) -> dict[str, object]:
    """The form's fields as the API takes them: numbers as integers or floats, as their setting
    is (where they parse; anything else is left for the schema to refuse), `env_kwargs` parsed
    from its JSON text.

    Raises:
        json.JSONDecodeError: `env_kwargs` is not JSON.
    """
    parsed: dict[str, object] = dict(given)
    for name, s in FORM_SETTINGS.items():
        if name in given and s.kind in (int, float):
            try:
                parsed[name] = s.kind(given[name])
            except ValueError:
                pass
    if "env_kwargs" in given:
        parsed["env_kwargs"] = json.loads(given["env_kwargs"])
    return parsed


@router.get("/", include_in_schema=False)
def home() -> Response:
    return RedirectResponse("/runs", status.HTTP_303_SEE_OTHER)


@router.get("/runs", response_class=HTMLResponse)
def runs_page(request: Request, session: SessionDep, me: PageSessionDep) -> Response:
    if _is_htmx(request):
        listed = runs.list_runs(session)
        return templates.TemplateResponse(request, "_run_table.html", {"runs": listed})
    return _runs_page(request, session, me)


@router.post("/runs", response_class=HTMLResponse)
async def start_run(
    request: Request, settings: SettingsDep, session: SessionDep, me: PageSessionDep
) -> Response:
    form = dict((await request.form()).items())
    # The rest reads the database and may import and probe an env: off the event loop.
    return await anyio.to_thread.run_sync(_start_run, request, settings, session, me, form)


def _start_run(
    request: Request,
    settings: Settings,
    session: Session,
    me: OverseerSession,
    form: dict[str, object],
) -> Response:
    check_csrf(me, str(form.pop("csrf_token", "")))
    require_admin(Identity(me.overseer, me.role))
    # Empty fields mean "the default".
    given = {k: str(v) for k, v in form.items() if v != ""}
    try:
        body = RunCreate.model_validate(_parsed(given))
        run = runs.create_run(
            settings.database_url, body, created_by=me.overseer, settings=settings
        )
    except ValidationError as exc:
        message = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())
        refused = [str(e["loc"][0]) for e in exc.errors() if e["loc"]]
        return _runs_page(request, session, me, given, message, refused)
    except json.JSONDecodeError as exc:
        message = f'env_kwargs: not JSON ({exc}); write an object, e.g. {{"is_slippery": false}}'
        return _runs_page(request, session, me, given, message, ["env_kwargs"])
    except OverseerError as exc:
        # The env (its id, kwargs or catastrophe rule) is what the trainer refuses.
        return _runs_page(request, session, me, given, str(exc), ["env"])
    return RedirectResponse(f"/runs/{run.id}", status.HTTP_303_SEE_OTHER)


@router.get("/runs/{run_id}", response_class=HTMLResponse)
def run_page(
    request: Request, run_id: int, settings: SettingsDep, session: SessionDep, me: PageSessionDep
) -> Response:
    snap = page.snapshot(session, run_id)
    if snap.waiting:
        assert snap.proposal is not None
        decisions.mark_shown(settings.database_url, snap.proposal)
    context = page.frame_context(snap, me.csrf_token)
    if _is_htmx(request):
        return templates.TemplateResponse(request, "_frame.html", context)
    context |= page.chart_context(session, snap.run)
    context |= {
        "overseer": me.overseer,
        "is_admin": me.role == "admin",
        "human_seconds": decisions.human_seconds(session, run_id),
        "dwell_ms": settings.decision_dwell_ms,
        "legend": frames.legend(frames.spec_key(runs.run_spec(snap.run))),
    }
    return templates.TemplateResponse(request, "run.html", context)


@router.get("/next", response_class=HTMLResponse)
def next_waiting(request: Request, session: SessionDep, me: PageSessionDep) -> Response:
    """The run whose proposal has waited longest for a person (N on a run page)."""
    proposal = decisions.oldest_waiting(session)
    if proposal is not None:
        return RedirectResponse(f"/runs/{proposal.run_id}", status.HTTP_303_SEE_OTHER)
    return _notice(
        request, me, "Next decision", "next-message",
        "Nothing waits for a person: no run has a proposal to decide.", again="/next",
    )  # fmt: skip


def _notice(
    request: Request,
    me: OverseerSession,
    heading: str,
    message_id: str,
    message: str,
    again: str | None = None,
) -> Response:
    """A page of one message (with `message_id` on it) and the way back to the runs."""
    context = {"heading": heading, "message_id": message_id, "message": message, "again": again}
    context |= {"overseer": me.overseer, "csrf_token": me.csrf_token}
    return templates.TemplateResponse(request, "notice.html", context)


@router.post("/runs/{run_id}/cancel")
def cancel_run(
    run_id: int,
    settings: SettingsDep,
    me: PageSessionDep,
    csrf_token: Annotated[str, Form()] = "",
) -> Response:
    """The admin's Cancel button on the run page."""
    check_csrf(me, csrf_token)
    require_admin(Identity(me.overseer, me.role))
    runs.cancel_run(settings.database_url, run_id, by=me.overseer)
    return RedirectResponse(f"/runs/{run_id}", status.HTTP_303_SEE_OTHER)


@router.post("/runs/{run_id}/undo", response_class=HTMLResponse)
def take_back(
    request: Request,
    run_id: int,
    settings: SettingsDep,
    me: PageSessionDep,
    csrf_token: Annotated[str, Form()] = "",
) -> Response:
    """The run page's "Take back" (U): the person's last decision, asked again or corrected."""
    check_csrf(me, csrf_token)
    try:
        done = undo.take_back(settings.database_url, run_id, overseer=me.overseer)
    except (NothingToTakeBackError, RunFinishedError) as exc:
        context = {"kind": "error", "message": str(exc)}
        code = status.HTTP_409_CONFLICT
    else:
        context = {"kind": "undo", "message": done.message, "outcome": done.outcome}
        code = status.HTTP_200_OK
    if _is_htmx(request):
        return templates.TemplateResponse(request, "_flash.html", context, status_code=code)
    return RedirectResponse(f"/runs/{run_id}", status.HTTP_303_SEE_OTHER)


@router.get("/compare", response_class=HTMLResponse)
def compare_page(request: Request, session: SessionDep, me: PageSessionDep) -> Response:
    """Runs overlaid: `?runs=1,2,3`, or `runs` repeated as the run list's checkboxes send it."""
    asked = [v for v in request.query_params.getlist("runs") if v.strip(" ,")]
    if not asked:  # the run list's Compare with nothing ticked
        return _notice(
            request, me, "Compare runs", "compare-message",
            "Nothing to compare yet: tick one or more runs in the list, then press Compare.",
        )  # fmt: skip
    try:
        run_ids = compare.parse_run_ids(asked)
    except ValueError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from None
    context = compare.compare_context(session, run_ids)
    context |= {"overseer": me.overseer, "csrf_token": me.csrf_token}
    return templates.TemplateResponse(request, "compare.html", context)


@router.post("/proposals/{proposal_id}/decide", response_class=HTMLResponse)
async def decide(
    request: Request,
    proposal_id: int,
    settings: SettingsDep,
    me: PageSessionDep,
    decision: Annotated[Literal["approve", "block"], Form()],
    csrf_token: Annotated[str, Form()] = "",
) -> Response:
    """A person's decision from the run page; the stream then shows the next proposal.

    Async, with the database work in one thread: the decision is on the way from a person's key
    to the next frame, and each part run in the thread pool was one more hop on a busy machine.
    """
    check_csrf(me, csrf_token)

    def store() -> tuple[int, int]:
        row = decisions.decide(
            settings.database_url,
            proposal_id,
            decision=decision,
            overseer=me.overseer,
            min_dwell_ms=settings.decision_dwell_ms,
        )
        with read_session(settings.database_url) as session:
            # The run's own number of the proposal, as its frame shows it (not the database id).
            seq = session.scalar(select(ProposalRow.seq).where(ProposalRow.id == proposal_id))
        return row.run_id, seq

    run_id = None
    try:
        run_id, seq = await anyio.to_thread.run_sync(store)
    except (AlreadyDecidedError, NotShownError) as exc:
        context = {"kind": "error", "message": str(exc)}
        code = status.HTTP_409_CONFLICT
    else:
        word = "Approved" if decision == "approve" else "Blocked"
        context = {"kind": decision, "message": f"{word} proposal {seq}."}
        code = status.HTTP_200_OK
    if _is_htmx(request):
        return templates.TemplateResponse(request, "_flash.html", context, status_code=code)
    if run_id is None:  # a 409: said, not dropped by a redirect
        context = {"code": code, "message": context["message"], "overseer": me.overseer,
                   "csrf_token": me.csrf_token}  # fmt: skip
        return templates.TemplateResponse(request, "error.html", context, status_code=code)
    return RedirectResponse(f"/runs/{run_id}", status.HTTP_303_SEE_OTHER)
