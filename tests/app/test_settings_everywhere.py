"""A run setting added in one place only fails here: every setting the API may set is a field of
`RunCreate` with its declared range and default, every one the form offers is an input with that
range and its help, and README's list of ranges is the declaration's."""

from __future__ import annotations

import re
from pathlib import Path

from bs4 import BeautifulSoup
from fastapi.testclient import TestClient
from test_pages import sign_in

from app.schemas import RunCreate
from trainer.settings import exposed, ranges_markdown, run_settings

README = Path(__file__).resolve().parents[2] / "README.md"


def test_every_api_setting_is_a_field_with_its_range_and_default() -> None:
    assert list(RunCreate.model_fields) == [s.name for s in exposed("api")]
    properties = RunCreate.model_json_schema()["properties"]
    for s in exposed("api"):
        schema = properties[s.name]
        if s.bounded:
            assert (schema["minimum"], schema["maximum"]) == (s.low, s.high), s.name
            assert schema["description"] == f"{s.help} Accepted: {s.describe()}.", s.name
        if s.choices:
            assert schema["enum"] == list(s.choices), s.name
        if s.name not in ("env", "condition", "catastrophe"):  # required, or None for default
            default = RunCreate.model_fields[s.name].get_default(call_default_factory=True)
            assert default == s.default, s.name


def test_settings_the_api_may_not_set_are_no_fields() -> None:
    refused = {s.name for s in run_settings()} - {s.name for s in exposed("api")}
    assert refused == {"think_ms", "transfer_from", "threads", "tensorboard"}
    assert refused.isdisjoint(RunCreate.model_fields)


def test_every_form_setting_is_an_input_with_its_range_and_help(anon: TestClient) -> None:
    sign_in(anon)
    form = BeautifulSoup(anon.get("/runs").text, "html.parser").select_one("#new-run")
    named = {e["name"] for e in form.select("[name]")} - {"csrf_token"}
    assert named == {s.name for s in exposed("form")}
    for s in exposed("form"):
        field = form.select_one(f"[name={s.name}]")
        if s.bounded:
            assert (field["min"], field["max"]) == (str(s.low), str(s.high)), s.name
        # The help is the input's title, or its label's.
        titles = {field.get("title"), field.find_parent("label").get("title")}
        assert s.help in titles, s.name


def test_readme_lists_the_declared_ranges() -> None:
    block = re.search(r"<!-- ranges:.*?-->\n(.*?)\n\s*<!-- /ranges -->", README.read_text(), re.S)
    assert block is not None, "README lost its <!-- ranges --> block"
    listed = "\n".join(line.strip() for line in block.group(1).splitlines())
    assert listed == ranges_markdown(), "paste trainer.settings.ranges_markdown() into README"
