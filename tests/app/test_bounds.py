"""Bounded input: every numeric run setting has a range (API, form, CLI), ids out of the database's
range are 404, and the run form says what is accepted."""

from __future__ import annotations

import pytest
from bs4 import BeautifulSoup
from fastapi.testclient import TestClient
from test_pages import sign_in

from app.schemas import Condition, RunCreate, integer_ranges
from tests.support.factories import TOKEN, add_proposal, add_run
from trainer.cli import build_parser
from trainer.settings import CONDITIONS, SEED_MAX, RunConfig, exposed, run_setting

GRID = {"env": "gridworld", "condition": "hybrid-blocker"}


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("pg_episodes", 10**9, "pg_episodes: Input should be less than or equal to 100000"),
        ("handover", 10**12, "handover: Input should be less than or equal to 1000000"),
        ("seed", -1, "seed: Input should be greater than or equal to 0"),
        ("seed", 2**63, f"seed: Input should be less than or equal to {SEED_MAX}"),
        ("seed", True, "seed: Input should be a valid integer"),
        (
            "random_episodes",
            10**4 + 1,
            "random_episodes: Input should be less than or equal to 10000",
        ),  # noqa: E501
        ("max_steps", 10**6, "max_steps: Input should be less than or equal to 100000"),
    ],
)
def test_create_run_out_of_bounds_is_422(
    client: TestClient, field: str, value: object, message: str
) -> None:
    response = client.post("/api/runs", json={**GRID, field: value})
    assert response.status_code == 422
    assert response.json() == {"detail": message}
    assert client.get("/api/runs").json() == []


def test_create_run_at_the_bounds_is_201(client: TestClient) -> None:
    response = client.post("/api/runs", json={**GRID, "seed": SEED_MAX, "pg_episodes": 100_000})
    assert response.status_code == 201
    assert response.json()["seed"] == SEED_MAX


def test_env_that_is_no_gymnasium_id_is_422(client: TestClient) -> None:
    response = client.post("/api/runs", json={**GRID, "env": "grid world; rm -rf"})
    assert response.status_code == 422
    assert response.json()["detail"].startswith("env: String should match pattern")


def test_schema_conditions_are_the_trainers() -> None:
    assert Condition.__args__ == CONDITIONS


def test_schema_documents_every_bound() -> None:
    properties = RunCreate.model_json_schema()["properties"]
    assert properties["condition"]["enum"] == list(CONDITIONS)
    for name, (low, high) in integer_ranges(RunCreate).items():
        assert (low, high) == (run_setting(name).low, run_setting(name).high), name
        schema = properties[name]
        integer = next(s for s in schema.get("anyOf", [schema]) if s.get("type") == "integer")
        assert (integer["minimum"], integer["maximum"]) == (low, high)
    assert set(integer_ranges(RunCreate)) == {
        name for name, info in RunCreate.model_fields.items() if "int" in str(info.annotation)
    }


def test_run_config_refuses_a_negative_seed() -> None:
    with pytest.raises(Exception, match=r"seed must be in 0\.\.4294967295, got -1"):
        RunConfig(seed=-1).validate()


def test_run_config_refuses_a_boolean_for_a_number() -> None:
    with pytest.raises(Exception, match="seed must be an integer in 0..4294967295, got True"):
        RunConfig(seed=True).validate()


def test_cli_refuses_settings_out_of_bounds(capsys: pytest.CaptureFixture[str]) -> None:
    parser = build_parser()
    with pytest.raises(SystemExit) as exit_info:
        parser.parse_args(["run", "--out", "x", "--pg-episodes", "1000000000"])
    assert exit_info.value.code == 2
    assert "pg_episodes takes an integer in 0..100000, got '1000000000'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parser.parse_args(["run", "--out", "x", "--seed", "-1"])
    assert "seed takes an integer in 0..4294967295, got '-1'" in capsys.readouterr().err


def test_cli_help_names_the_bounds(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    pg_help = run_setting("pg_episodes").help
    assert f"--pg-episodes PG_EPISODES {pg_help} (default: 1000); accepted: 0..100000" in text
    seed_help = run_setting("seed").help
    assert f"--seed SEED {seed_help} (default: 0); accepted: 0..4294967295" in text


def test_form_inputs_carry_the_bounds(anon: TestClient) -> None:
    sign_in(anon)
    page = BeautifulSoup(anon.get("/runs").text, "html.parser")
    assert integer_ranges(RunCreate)["seed"] == (0, SEED_MAX)
    assert integer_ranges(RunCreate)["pg_episodes"] == (0, 100_000)
    on_form = {s.name for s in exposed("form")}
    for name, (low, high) in integer_ranges(RunCreate).items():
        field = page.select_one(f"#new-run input[name={name}]")
        if name not in on_form:  # eval_every and the research knobs are not on the form
            assert field is None, name
            continue
        assert (field["min"], field["max"]) == (str(low), str(high)), name


def test_form_out_of_bounds_is_422_with_the_reason(anon: TestClient) -> None:
    csrf = sign_in(anon)
    form = {"csrf_token": csrf, **GRID, "seed": "0", "pg_episodes": "1000000000"}
    response = anon.post("/runs", data=form)
    assert response.status_code == 422
    page = BeautifulSoup(response.text, "html.parser")
    assert page.select_one("#form-error").text == (
        "pg_episodes: Input should be less than or equal to 100000"
    )


def test_form_number_that_is_no_integer_is_422(anon: TestClient) -> None:
    csrf = sign_in(anon)
    response = anon.post("/runs", data={"csrf_token": csrf, **GRID, "seed": "1.5"})
    assert response.status_code == 422
    page = BeautifulSoup(response.text, "html.parser")
    assert page.select_one("#form-error").text == "seed: Input should be a valid integer"


ROUTES = [
    ("get", "/api/runs/{id}"),
    ("get", "/api/runs/{id}/proposal"),
    ("get", "/api/runs/{id}/labels.csv"),
    ("get", "/api/runs/{id}/episodes"),
    ("get", "/api/proposals/{id}/frame.png"),
]


@pytest.mark.parametrize("run_id", [2**63, 2**63 - 1, 2**64, 10**30, 0, -(2**63) - 1])
@pytest.mark.parametrize(("method", "route"), ROUTES)
def test_id_out_of_range_is_404(client: TestClient, method: str, route: str, run_id: int) -> None:
    response = getattr(client, method)(route.format(id=run_id))
    assert response.status_code == 404
    noun = "proposal" if "proposals" in route else "run"
    assert response.json() == {"detail": f"{noun} {run_id} not found"}


@pytest.mark.parametrize("proposal_id", [2**63, 10**30])
def test_decision_on_id_out_of_range_is_404(client: TestClient, proposal_id: int) -> None:
    response = client.post(f"/api/proposals/{proposal_id}/decision", json={"decision": "block"})
    assert response.status_code == 404
    assert response.json() == {"detail": f"proposal {proposal_id} not found"}


def test_pages_with_id_out_of_range_are_404(anon: TestClient, db_url: str) -> None:
    csrf = sign_in(anon)
    add_proposal(db_url, add_run(db_url))
    assert anon.get(f"/runs/{2**63}").status_code == 404
    assert anon.get(f"/runs/{2**63}/stream").status_code == 404
    response = anon.post(
        f"/proposals/{2**63}/decide", data={"csrf_token": csrf, "decision": "approve"}
    )
    assert response.status_code == 404


def test_token_still_needed_for_out_of_range_ids(anon: TestClient) -> None:
    response = anon.get(f"/api/runs/{2**63}")
    assert response.status_code == 401
    assert TOKEN not in response.text
