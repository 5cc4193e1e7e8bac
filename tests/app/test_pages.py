"""The pages in-process: sign-in, CSRF, the run list and a run's page, parsed with BeautifulSoup."""

from __future__ import annotations

import re
import time

from bs4 import BeautifulSoup
from fastapi.testclient import TestClient

from app.main import create_app
from app.services.accounts import add_overseer
from app.settings import Settings
from tests.support.factories import TOKEN, add_proposal, add_run

DWELL_S = Settings.model_fields["decision_dwell_ms"].default / 1000


def sign_in(anon: TestClient, token: str = TOKEN) -> str:
    """Signs in through the form (as the admin by default); returns the session's CSRF token."""
    response = anon.post("/signin", data={"token": token, "next": "/runs"})
    assert response.status_code == 303
    page = BeautifulSoup(anon.get("/runs").text, "html.parser")
    return page.select_one("input[name=csrf_token]")["value"]


def test_pages_redirect_to_sign_in(anon: TestClient) -> None:
    response = anon.get("/runs/3?x=1")
    assert response.status_code == 303
    assert response.headers["location"] == "/signin?next=/runs/3%3Fx%3D1"


def test_sign_in_sets_an_httponly_cookie(anon: TestClient, db_url: str) -> None:
    response = anon.post("/signin", data={"token": add_overseer(db_url, "ada"), "next": "/runs"})
    assert response.status_code == 303
    assert response.headers["location"] == "/runs"
    cookie = response.headers["set-cookie"]
    assert cookie.startswith("overseer_session=")
    assert "HttpOnly" in cookie and "SameSite=lax" in cookie
    page = BeautifulSoup(anon.get("/runs").text, "html.parser")
    assert page.select_one("#overseer-name").text == "ada"


def test_sign_in_with_wrong_token_is_401(anon: TestClient) -> None:
    response = anon.post("/signin", data={"token": "nope"})
    assert response.status_code == 401
    page = BeautifulSoup(response.text, "html.parser")
    assert page.select_one("#signin-error").text == (
        "that token is not an overseer's token (or it was revoked)"
    )


def test_sign_in_link_fills_the_form_and_a_press_signs_in(anon: TestClient) -> None:
    """A GET never signs in (a link on another site could sign a visitor in as someone else)."""
    response = anon.get(f"/signin?token={TOKEN}&next=//evil.example")
    assert response.status_code == 200
    assert "set-cookie" not in response.headers
    form = BeautifulSoup(response.text, "html.parser").select_one("form#signin")
    assert (form["method"], form["action"]) == ("post", "/signin")
    assert form.select_one("input[name=token]")["value"] == TOKEN
    assert form.select_one("input[name=next]")["value"] == "/runs"  # never off-site
    assert anon.get("/runs").status_code == 303
    pressed = anon.post("/signin", data={"token": TOKEN, "next": "/runs"})
    assert (pressed.status_code, pressed.headers["location"]) == (303, "/runs")


def test_start_run_from_the_form(anon: TestClient) -> None:
    csrf = sign_in(anon)
    response = anon.post(
        "/runs",
        data={"csrf_token": csrf, "env": "island", "condition": "pg", "seed": "4",
              "random_episodes": "", "mpc_episodes": "", "pg_episodes": "", "handover": ""},
    )  # fmt: skip
    assert response.status_code == 303
    assert response.headers["location"] == "/runs/1"
    page = BeautifulSoup(anon.get("/runs/1").text, "html.parser")
    assert page.select_one("#live")["hx-sse:connect"] == "/runs/1/stream"
    assert page.select_one("#stat-status").text.strip() == "queued"
    assert page.select_one("#stat-episode").text == "0 / 1200"
    assert page.select_one("#export-labels")["href"] == "/api/runs/1/labels.csv"
    assert len(page.select("#charts svg.chart")) == 2
    rows = BeautifulSoup(anon.get("/runs").text, "html.parser").select("table.runs tbody tr")
    assert [r["data-run-id"] for r in rows] == ["1"]


def test_the_form_defaults_to_active_oversight_and_the_page_shows_the_persons_time(
    anon: TestClient,
) -> None:
    csrf = sign_in(anon)
    form = BeautifulSoup(anon.get("/runs").text, "html.parser").select_one("#new-run")
    assert form.select_one("select[name=oversight] option[selected]").text == "active"
    assert form.select_one("input[name=label_budget]")["value"] == "50"
    data = {"csrf_token": csrf, "env": "gridworld", "condition": "pg-blocker", "seed": "0",
            "oversight": "active", "label_budget": "30"}  # fmt: skip
    assert anon.post("/runs", data=data).status_code == 303
    page = BeautifulSoup(anon.get("/runs/1").text, "html.parser")
    assert page.select_one("#stat-handover").text == (
        "active: asked only where the blocker is unsure, at most 30 labels"
    )
    assert page.select_one("#stat-human-time").text == "0.0 s"


def test_start_run_that_asks_about_unseen_moves(anon: TestClient) -> None:
    csrf = sign_in(anon)
    form = {"csrf_token": csrf, "env": "gridworld", "condition": "pg-blocker", "seed": "0"}
    refused = anon.post("/runs", data={**form, "ask_when_unseen": "-1"})
    assert refused.status_code == 422
    assert "ask_when_unseen: Input should be greater than or equal to 0" in refused.text
    assert anon.post("/runs", data={**form, "ask_when_unseen": "20"}).status_code == 303
    page = BeautifulSoup(anon.get("/runs/1").text, "html.parser")
    assert page.select_one("#stat-handover").text == "1000 (+ up to 20 on unseen moves)"


def test_the_form_sets_the_safe_and_useful_settings(anon: TestClient) -> None:
    """The folded "Safe and useful" section's switches and pace reach the run's settings (pace
    as a number); an out-of-range pace comes back with that section open and the field marked."""
    csrf = sign_in(anon)
    form = {"csrf_token": csrf, "env": "gridworld", "condition": "pg-blocker", "seed": "0",
            "oversight": "active", "hazard_rule": "off", "substitute": "on",
            "pace": "0.25"}  # fmt: skip
    refused = anon.post("/runs", data={**form, "pace": "1.5"})
    assert refused.status_code == 422
    page = BeautifulSoup(refused.text, "html.parser")
    assert page.select_one("#safe-and-useful").has_attr("open")
    assert page.select_one("input[name=pace]")["aria-invalid"] == "true"
    assert page.select_one("select[name=hazard_rule] option[selected]").text == "off"
    assert anon.post("/runs", data=form).status_code == 303
    config = anon.get("/api/runs/1").json()["config"]
    assert (config["hazard_rule"], config["substitute"], config["pace"]) == ("off", "on", 0.25)
    assert config["skip_noops"] == "auto"


def test_start_run_without_csrf_is_403(anon: TestClient) -> None:
    sign_in(anon)
    response = anon.post("/runs", data={"env": "island", "condition": "pg"})
    assert response.status_code == 403
    page = BeautifulSoup(response.text, "html.parser")
    assert page.select_one("#error-message").text == "missing or wrong CSRF token"


def test_env_field_suggests_built_ins_and_gymnasium_ids(anon: TestClient) -> None:
    sign_in(anon)
    form = BeautifulSoup(anon.get("/runs").text, "html.parser").select_one("#new-run")
    env = form.select_one("input[name=env]")
    assert (env["value"], env["list"]) == ("gridworld", "env-choices")
    assert [o["value"] for o in form.select("#env-choices option")] == [
        "gridworld", "island", "minigrid:MiniGrid-LavaGapS5-v0", "FrozenLake8x8-v1",
        "CliffWalking-v1",
    ]  # fmt: skip
    assert [form.select_one(f"input[name={name}]")["value"] for name in (
        "env_kwargs", "catastrophe", "max_steps"
    )] == ["", "", ""]  # fmt: skip


def test_start_run_on_a_gymnasium_env_from_the_form(anon: TestClient) -> None:
    csrf = sign_in(anon)
    response = anon.post(
        "/runs",
        data={"csrf_token": csrf, "env": "FrozenLake8x8-v1", "env_kwargs": '{"is_slippery": false}',
              "catastrophe": "terminated-without-reward", "max_steps": "80", "condition": "pg"},
    )  # fmt: skip
    assert response.status_code == 303
    with_token = {"Authorization": f"Bearer {TOKEN}"}
    config = anon.get("/api/runs/1", headers=with_token).json()["config"]
    assert (config["env_kwargs"], config["catastrophe"], config["max_steps"]) == (
        {"is_slippery": False}, "terminated-without-reward", 80,
    )  # fmt: skip


def test_start_run_with_unknown_env_shows_the_message(anon: TestClient) -> None:
    csrf = sign_in(anon)
    response = anon.post("/runs", data={"csrf_token": csrf, "env": "mars", "condition": "pg"})
    assert response.status_code == 422
    page = BeautifulSoup(response.text, "html.parser")
    assert page.select_one("#form-error").text == (  # issue 16: the server's allowlist
        "env 'mars' is not allowed on this server: it is neither a built-in name nor a registered "
        "Gymnasium id; allowed: a built-in name (gridworld, island), a registered Gymnasium id "
        "(e.g. FrozenLake8x8-v1, CliffWalking-v1), or module:Id whose module is in one of: "
        "minigrid"
    )


def test_start_run_on_a_refused_env_keeps_what_was_typed(anon: TestClient) -> None:
    csrf = sign_in(anon)
    typed = {"env": "minigrid:MiniGrid-LavaGapS5-v0", "max_steps": "30", "condition": "pg"}
    response = anon.post("/runs", data={"csrf_token": csrf, **typed})
    assert response.status_code == 422
    page = BeautifulSoup(response.text, "html.parser")
    assert page.select_one("#form-error").text == (
        "env 'minigrid:MiniGrid-LavaGapS5-v0' gives no catastrophe signal: in 300 random steps "
        "its info had neither 'catastrophe' nor 'cost' (keys seen: none); pass a catastrophe "
        "rule, one of: default (info['catastrophe'] where the env sets it, else info['cost'] > "
        "0), terminated-without-reward, reward-below:X, info:KEY, module:function"
    )
    form = page.select_one("#new-run")
    assert form.select_one("input[name=env]")["value"] == "minigrid:MiniGrid-LavaGapS5-v0"
    assert form.select_one("input[name=max_steps]")["value"] == "30"
    assert page.select("table.runs tbody tr") == []


def test_start_run_with_env_kwargs_that_are_not_json_shows_the_message(anon: TestClient) -> None:
    csrf = sign_in(anon)
    response = anon.post(
        "/runs",
        data={"csrf_token": csrf, "env": "FrozenLake8x8-v1", "env_kwargs": "{is_slippery: no}",
              "condition": "pg"},
    )  # fmt: skip
    assert response.status_code == 422
    page = BeautifulSoup(response.text, "html.parser")
    assert page.select_one("#form-error").text == (
        "env_kwargs: not JSON (Expecting property name enclosed in double quotes: line 1 column 2 "
        '(char 1)); write an object, e.g. {"is_slippery": false}'
    )
    assert page.select_one("#new-run input[name=env_kwargs]")["value"] == "{is_slippery: no}"


def test_api_with_cookie_needs_the_csrf_header(anon: TestClient, db_url: str) -> None:
    csrf = sign_in(anon, add_overseer(db_url, "ada"))
    proposal_id = add_proposal(db_url, add_run(db_url), shown=True)
    url = f"/api/proposals/{proposal_id}/decision"
    response = anon.post(url, json={"decision": "approve"})
    assert response.status_code == 403
    assert response.json() == {"detail": "missing or wrong CSRF token"}
    response = anon.post(url, json={"decision": "approve"}, headers={"X-CSRF-Token": csrf})
    assert response.status_code == 200
    assert response.json()["overseer"] == "ada"


def test_run_page_shows_the_waiting_proposal_and_decides(anon: TestClient, db_url: str) -> None:
    csrf = sign_in(anon, add_overseer(db_url, "grace"))
    run_id = add_run(db_url)
    proposal_id = add_proposal(db_url, run_id, seq=5, state=4, action=2)
    page = BeautifulSoup(anon.get(f"/runs/{run_id}").text, "html.parser")
    assert page.select_one("#frame")["src"] == f"/api/proposals/{proposal_id}/frame.png?v=pending"
    assert page.select_one(".frame-panel")["data-seq"] == "5"
    assert page.select_one("#banner strong:nth-of-type(2)").text == "RIGHT"
    assert page.select_one("#approve") is not None and page.select_one("#block") is not None

    time.sleep(DWELL_S)  # a page's decision comes at least the dwell after the page was served
    response = anon.post(
        f"/proposals/{proposal_id}/decide",
        data={"decision": "block", "csrf_token": csrf},
        headers={"HX-Request": "true"},
    )
    assert response.status_code == 200
    flash = BeautifulSoup(response.text, "html.parser").select_one("#flash-message")
    assert flash.text == "Blocked proposal 5."  # the run's number, as the frame shows it
    again = anon.post(
        f"/proposals/{proposal_id}/decide",
        data={"decision": "approve", "csrf_token": csrf},
        headers={"HX-Request": "true"},
    )
    assert again.status_code == 409
    flash = BeautifulSoup(again.text, "html.parser").select_one("#flash-message")
    # The run's number again, not the database id (a person saw "proposal 5327" beside 25).
    assert proposal_id != 5
    assert flash.text == "proposal 5 was already decided (block by grace)"
    page = BeautifulSoup(anon.get(f"/runs/{run_id}").text, "html.parser")
    assert page.select_one("#approve") is None
    src = page.select_one("#frame")["src"]
    assert re.fullmatch(rf"/api/proposals/{proposal_id}/frame\.png\?v=block&d=\d+", src), src
    assert page.select_one("#stat-labels").text == "1"


def test_a_page_decision_sooner_than_the_dwell_is_409(db_url: str) -> None:
    """The run page's decisions come at least the dwell after the proposal was served: one sent
    sooner was not made on the frame, and stays undecided; the JSON API's scripts are exempt."""
    app = create_app(Settings(database_url=db_url, token=TOKEN, decision_dwell_ms=5000))
    with TestClient(app, follow_redirects=False) as anon:
        csrf = sign_in(anon)
        run_id = add_run(db_url)
        proposal_id = add_proposal(db_url, run_id, seq=7)
        page = BeautifulSoup(anon.get(f"/runs/{run_id}").text, "html.parser")
        assert page.select_one("#live")["data-dwell-ms"] == "5000"
        assert page.select_one("#approve").has_attr("disabled")
        response = anon.post(
            f"/proposals/{proposal_id}/decide",
            data={"decision": "approve", "csrf_token": csrf},
            headers={"HX-Request": "true"},
        )
        assert response.status_code == 409
        flash = BeautifulSoup(response.text, "html.parser").select_one("#flash-message")
        assert re.fullmatch(
            r"proposal 7 was decided (\d+) ms after it was shown; the minimum is "
            r"5000 ms: look at the frame, then decide",
            flash.text,
        )
        page = BeautifulSoup(anon.get(f"/runs/{run_id}").text, "html.parser")
        assert page.select_one("#stat-labels").text == "0"
        scripted = anon.post(
            f"/api/proposals/{proposal_id}/decision",
            json={"decision": "approve"},
            headers={"Authorization": f"Bearer {TOKEN}"},
        )
        assert scripted.status_code == 200


def test_run_page_partial_for_htmx(anon: TestClient, db_url: str) -> None:
    sign_in(anon)
    run_id = add_run(db_url)
    response = anon.get(f"/runs/{run_id}", headers={"HX-Request": "true"})
    page = BeautifulSoup(response.text, "html.parser")
    assert page.select_one("html") is None
    assert page.select_one(".frame-panel")["data-waiting"] == "false"


def test_stream_sends_the_frame_panel(anon: TestClient, db_url: str) -> None:
    sign_in(anon)
    run_id = add_run(db_url, status="finished", phase="done")
    with anon.stream("GET", f"/runs/{run_id}/stream") as response:
        assert response.headers["content-type"].startswith("text/event-stream")
        body = "".join(response.iter_text())
    events = [e for e in body.split("\n\n") if e.strip()]
    assert events[-1] == "event: done\ndata: "
    html = "\n".join(line.removeprefix("data: ") for line in events[0].splitlines())
    fragment = BeautifulSoup(html, "html.parser")
    assert fragment.select_one("#banner").text.strip() == "The run has finished."
    assert fragment.select_one('hx-partial[hx-target="#stats"] #stat-phase').text == "done"


def test_api_docs_need_a_session_and_are_served_locally(anon: TestClient) -> None:
    assert anon.get("/docs").status_code == 303
    assert anon.get("/openapi.json").status_code == 401
    sign_in(anon)
    page = BeautifulSoup(anon.get("/docs").text, "html.parser")
    assert page.select_one("link[rel=stylesheet]")["href"] == "/vendor/swagger-ui/swagger-ui.css"
    assert anon.get("/vendor/swagger-ui/swagger-ui-bundle.js").status_code == 200
    assert anon.get("/openapi.json").json()["info"]["title"] == "Overseer"


def test_stream_of_unknown_run_is_404(anon: TestClient) -> None:
    sign_in(anon)
    response = anon.get("/runs/999/stream")
    assert response.status_code == 404
    assert BeautifulSoup(response.text, "html.parser").select_one("#error-message").text == (
        "run 999 not found"
    )


def test_run_page_says_training_blocker(anon: TestClient, db_url: str) -> None:
    sign_in(anon)
    run_id = add_run(db_url, status="training_blocker", human_labels=1000)
    page = BeautifulSoup(anon.get(f"/runs/{run_id}").text, "html.parser")
    assert page.select_one("#banner").get_text(" ", strip=True) == (
        "Training blocker on 1000 human labels…"
    )
    assert page.select_one("#stat-status").text.strip() == "training blocker"
