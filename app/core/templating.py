"""The Jinja2 templates, shared by the page and stream routers."""

from __future__ import annotations

from pathlib import Path

from fastapi.templating import Jinja2Templates

templates = Jinja2Templates(directory=Path(__file__).resolve().parents[2] / "templates")
