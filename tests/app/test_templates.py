"""The templates hold no inline script, event handler or style attribute: the pages run under a
Content-Security-Policy of `default-src 'self'` (their behaviour is in static/app.js)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

TEMPLATES = sorted((Path(__file__).resolve().parents[2] / "templates").glob("*.html"))


@pytest.mark.parametrize("path", TEMPLATES, ids=lambda p: p.name)
def test_no_inline_script_handler_or_style(path: Path) -> None:
    text = path.read_text()
    assert not re.findall(r"\son[a-z]+\s*=", text), "an inline event handler"
    assert not re.findall(r"\sstyle\s*=", text), "an inline style attribute"
    assert not re.findall(r"<style", text), "an inline style element"
    scripts = re.findall(r"<script\b[^>]*>", text)
    assert all("src=" in tag for tag in scripts), "an inline script"
    assert "javascript:" not in text
