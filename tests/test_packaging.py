"""The wheel ships the app and the trainer, and none of the test tooling."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TOOLING = ("LiveServer", "PostgresServer", "StreamReader", "pg_ctl", "initdb")
"""What only test tooling names: live servers, the throwaway PostgreSQL, stream readers."""


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> zipfile.ZipFile:
    """The wheel built from a copy of the checkout (so the build leaves nothing in it)."""
    tmp = tmp_path_factory.mktemp("wheel")
    source = tmp / "src"
    shutil.copytree(
        REPO,
        source,
        ignore=shutil.ignore_patterns(
            ".git", ".venv", "node_modules", "build", "*.egg-info", "runs", "results",
            "__pycache__", ".pytest_cache", ".ruff_cache", "*.sqlite*",
        ),
    )  # fmt: skip
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
         "-w", str(tmp / "dist"), str(source)],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    (built,) = (tmp / "dist").glob("overseer-*.whl")
    return zipfile.ZipFile(built)


def test_wheel_holds_the_app_and_the_trainer_only(wheel: zipfile.ZipFile) -> None:
    tops = {name.split("/")[0] for name in wheel.namelist()}
    assert tops == {"app", "trainer", "overseer-0.1.0.dist-info"}


def test_wheel_holds_no_test_tooling(wheel: zipfile.ZipFile) -> None:
    sources = [name for name in wheel.namelist() if name.endswith(".py")]
    naming = {
        name: [word for word in TOOLING if word in wheel.read(name).decode()] for name in sources
    }
    assert {name: words for name, words in naming.items() if words} == {}
