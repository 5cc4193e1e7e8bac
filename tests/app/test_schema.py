"""Schema = behaviour: schemathesis, with every check, against a real server; 0 failures.

Bounded and deterministic (`--generation-deterministic`, one worker, a fixed number of cases per
operation), so it reads the same on every run; it covers whatever operations the schema lists.
The longer run is `benchmarks/schema_fuzz.py`.
"""

from __future__ import annotations

import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import ENGINES, fresh_database
from fastapi.testclient import TestClient

from tests.support.factories import TOKEN, add_proposal, add_run
from tests.support.servers import LiveServer

CONFIG = Path(__file__).with_name("schemathesis.toml")
CASES_PER_OPERATION = 10
FUZZ_SETTINGS = {"OVERSEER_SIGNIN_LIMIT": "1000000"}
"""schemathesis probes every operation with wrong tokens, from one address: past the limit they
would be 429, by design (tests/app/test_accounts.py), where its check wants 401."""


def schemathesis_command(server: LiveServer, cases: int, deterministic: bool = True) -> list[str]:
    """The schemathesis CLI against `server`, every check, `cases` per operation."""
    command = [
        sys.executable, "-m", "schemathesis.cli", "--config-file", str(CONFIG), "--no-color",
        "run", f"{server.url}/openapi.json", "-H", f"Authorization: Bearer {server.token}",
        "--checks", "all", "--max-examples", str(cases), "--workers", "1",
        "--request-timeout", "20",
    ]  # fmt: skip
    return [*command, "--generation-deterministic"] if deterministic else command


def generated_and_failed(output: str) -> tuple[int, int]:
    summary = re.search(r"(\d+) generated, (?:(\d+) found|(\d+) passed)", output)
    assert summary is not None, output[-3000:]
    failures = re.search(r"(\d+) failures?", output.splitlines()[-1])
    return int(summary.group(1)), int(failures.group(1)) if failures else 0


@pytest.fixture(scope="module", params=ENGINES)
def server(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[LiveServer]:
    """A real server (no worker) with runs that have proposals waiting, for the links to reach."""
    tmp = tmp_path_factory.mktemp("schema")
    url = fresh_database(request, request.param, tmp)
    live = LiveServer(tmp, token=TOKEN, database_url=url, settings=FUZZ_SETTINGS)
    for seq in range(3):
        add_proposal(live.db_url, add_run(live.db_url), seq=seq)
    live.start_server()
    try:
        yield live
    finally:
        live.stop()


ENV_GAP = re.compile(r"cannot build env|env '.*' (gives no catastrophe signal|is too large)")
STATED_GAPS = {
    "POST /api/runs": ENV_GAP,
    "POST /api/external/runs": ENV_GAP,
    "POST /api/external/runs/{run_id}/proposals": re.compile(
        r"action \d+ is not one of the env's \d+ actions"
    ),
    "POST /api/external/runs/{run_id}/report": re.compile(
        r"decisions \[.*\] come without their episode's executed actions"
        r"|action \d+ is not one of the env's \d+ actions"
    ),
}
"""Schema-valid requests the server refuses (422) for a rule no JSON schema can state. The schema
lists the envs that build and have discrete actions (`env` is an enum), but whether one builds
with the `env_kwargs` given, how large its table then is against `max_steps`, and whether it
signals the catastrophe rule, is the env's own code's to say; how many actions an external run's
env has is that stored run's (the path's id), not the schema's; a blocker decision at `step`
needs that many of its episode's executed actions in the same batch (a relation between two
values of the body). These, and only these, may be schemathesis's findings; nothing in its
config widens what it accepts."""


def failures_by_operation(output: str) -> dict[str, list[tuple[str, str, str]]]:
    """schemathesis's failures: operation -> [(check code, status, detail)]."""
    found: dict[str, list[tuple[str, str, str]]] = {}
    sections = re.split(r"^_+ ([A-Z]+ \S+) _+$", output.split("=== WARNINGS")[0], flags=re.M)
    for operation, text in zip(sections[1::2], sections[2::2], strict=True):
        for case in re.split(r"^\d+\. Test Case ID", text, flags=re.M)[1:]:
            code = re.search(r"^- (ST\d+)", case, re.M)
            answer = re.search(r"^\[(\d{3})\][^\n]*\n\n\s*`(.*)`$", case, re.M)
            found.setdefault(operation, []).append(
                (code.group(1) if code else "?", *(answer.groups() if answer else ("?", case)))
            )
    return found


def test_schemathesis_every_check_finds_only_the_stated_gaps(
    server: LiveServer, tmp_path: Path
) -> None:
    result = subprocess.run(
        schemathesis_command(server, CASES_PER_OPERATION),
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,  # schemathesis keeps a cache in its working folder
    )
    output = result.stdout + result.stderr
    generated, failed = generated_and_failed(output)
    found = failures_by_operation(output)
    assert sum(len(cases) for cases in found.values()) == failed, output[-6000:]
    for operation, cases in found.items():
        for code, status, detail in cases:
            gap = STATED_GAPS.get(operation)
            assert (code, status) == ("ST202", "422"), (operation, detail)
            assert gap is not None and gap.search(detail), (operation, detail)
    assert generated >= 300, output[-2000:]


def test_every_error_answer_is_documented_as_sent(client: TestClient) -> None:
    schema = client.get("/openapi.json").json()
    assert "HTTPValidationError" not in schema["components"]["schemas"]
    for path, operations in schema["paths"].items():
        for method, operation in operations.items():
            for code, response in operation["responses"].items():
                if code.startswith(("4", "5")):
                    body = response["content"]["application/json"]["schema"]
                    assert body == {"$ref": "#/components/schemas/ErrorOut"}, (method, path, code)
    create = schema["paths"]["/api/runs"]["post"]["responses"]
    assert sorted(create) == ["201", "400", "401", "403", "413", "422", "429", "503"]


def test_the_schema_lists_the_envs_this_server_runs(client: TestClient) -> None:
    schema = client.get("/openapi.json").json()["components"]["schemas"]
    for body in ("RunCreate", "ExternalRunCreate"):
        envs = schema[body]["properties"]["env"]["enum"]
        assert {"gridworld", "island", "FrozenLake8x8-v1", "minigrid:MiniGrid-LavaGapS5-v0"} <= set(
            envs
        )
        # Registered, but its actions are continuous; Minigrid's ids need their module named.
        assert "Pendulum-v1" not in envs and "MiniGrid-LavaGapS5-v0" not in envs


def test_an_env_the_schema_does_not_list_is_refused(client: TestClient) -> None:
    response = client.post("/api/runs", json={"env": "Pendulum-v1", "condition": "hybrid-blocker"})
    assert response.status_code == 422
    assert response.json()["detail"].startswith("env 'Pendulum-v1' has action space Box(")


def test_method_not_allowed_names_every_method_of_the_path(client: TestClient) -> None:
    response = client.delete("/api/runs")
    assert response.status_code == 405
    assert response.headers["allow"] == "GET, POST"
    assert response.json() == {"detail": "Method Not Allowed"}
