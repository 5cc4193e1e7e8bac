"""docker-compose.yml: checked with `docker compose config` where Docker exists, and always parsed
and held against the app's settings (there is no Docker daemon on the machines the tests run on)."""

from __future__ import annotations

import re
import shutil
import subprocess

import pytest
import yaml

from app.cli import build_parser
from app.settings import Settings
from tests.support.servers import REPO

COMPOSE = REPO / "docker-compose.yml"
SECRETS = {"OVERSEER_TOKEN": "t" * 24, "POSTGRES_PASSWORD": "p" * 24}


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def interpolate(value: str) -> str:
    """`${NAME:?message}` as compose fills it, from SECRETS."""
    return re.sub(r"\$\{(\w+):\?[^}]*\}", lambda m: SECRETS[m.group(1)], value)


def test_docker_compose_config_accepts_it() -> None:
    docker = shutil.which("docker")
    has_compose = docker is not None and subprocess.run(
        [docker, "compose", "version"], capture_output=True, timeout=30
    ).returncode == 0  # fmt: skip
    if not has_compose:
        pytest.skip("no docker compose here; the other tests of this module check the file")
    done = subprocess.run(
        [docker, "compose", "-f", str(COMPOSE), "config", "--quiet"],
        env=SECRETS, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr


def test_postgresql_web_and_a_scalable_worker_with_healthchecks(compose: dict) -> None:
    services = compose["services"]
    assert set(services) == {"db", "web", "worker"}
    for name, service in services.items():
        assert service["healthcheck"]["test"], f"{name} has no healthcheck"
    assert services["db"]["image"].startswith("postgres:")
    volume, _, mount = services["db"]["volumes"][0].partition(":")
    assert volume in compose["volumes"] and mount == "/var/lib/postgresql/data"
    worker = services["worker"]
    # `docker compose up --scale worker=4` needs no fixed name and no host port.
    assert "container_name" not in worker and "ports" not in worker
    assert worker["depends_on"] == {"web": {"condition": "service_healthy"}}
    assert services["web"]["depends_on"] == {"db": {"condition": "service_healthy"}}
    assert all(port.startswith("127.0.0.1:") for port in services["web"]["ports"])


def test_the_app_services_point_at_the_db_service_with_settings_the_app_knows(
    compose: dict,
) -> None:
    known = {f"OVERSEER_{name.upper()}" for name in Settings.model_fields}
    for name in ("web", "worker"):
        environment = compose["services"][name]["environment"]
        assert set(environment) <= known, f"{name}: unknown settings {set(environment) - known}"
        url = environment["OVERSEER_DATABASE_URL"]
        assert url.startswith("postgresql+psycopg://overseer:") and url.endswith(
            "@db:5432/overseer"
        )
    web = compose["services"]["web"]["environment"]
    settings = Settings(
        **{k.removeprefix("OVERSEER_").lower(): interpolate(v) for k, v in web.items()}
    )
    assert (settings.host, settings.port, settings.token) == ("0.0.0.0", 8000, "t" * 24)
    assert settings.database_url == f"postgresql+psycopg://overseer:{'p' * 24}@db:5432/overseer"


def test_the_commands_it_runs_exist(compose: dict) -> None:
    parser = build_parser()
    for name in ("web", "worker"):
        command = compose["services"][name]["command"]
        assert command[0] == "overseer"
        parser.parse_args(command[1:])  # exits 2 on an unknown command or flag
    check = compose["services"]["worker"]["healthcheck"]["test"]
    assert check[:2] == ["CMD", "overseer"]
    parser.parse_args(check[2:])
