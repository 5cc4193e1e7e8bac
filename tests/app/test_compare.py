"""The comparison page in-process: runs overlaid on two charts, its table, and its bad input."""

from __future__ import annotations

from urllib.parse import quote

import pytest
from bs4 import BeautifulSoup
from fastapi.testclient import TestClient
from test_pages import sign_in

from app.live.charts import PALETTE, Series, line_chart, lines_chart
from tests.support.factories import add_episodes, add_run

ACCEPTED = "runs must be run ids separated by commas, e.g. ?runs=1,2"


def three_runs(url: str) -> list[int]:
    """Three stored runs with evaluations every other episode and a few catastrophes."""
    first = add_run(url, env="gridworld", condition="hybrid-blocker", seed=0, human_labels=40)
    second = add_run(url, env="island", condition="pg", seed=4, total_episodes=9)
    third = add_run(url, env="gridworld", condition="mpc", seed=1)
    add_episodes(url, first, [(None, True), (-100.0, False), (None, False), (45.0, False)])
    add_episodes(url, second, [(None, True), (12.5, True), (None, True), (12.5, False)])
    add_episodes(url, third, [(None, False), (30.0, True)])
    return [first, second, third]


def page(client: TestClient, url: str) -> BeautifulSoup:
    response = client.get(url)
    assert response.status_code == 200, response.text
    return BeautifulSoup(response.text, "html.parser")


def test_compare_overlays_the_runs_with_a_legend(anon: TestClient, db_url: str) -> None:
    sign_in(anon)
    first, second, third = three_runs(db_url)
    soup = page(anon, f"/compare?runs={second},{first},{third}")
    order = [str(second), str(first), str(third)]
    for chart in ("#chart-reward", "#chart-catastrophes"):
        lines = soup.select(f"{chart} .series")
        assert [line["data-series"] for line in lines] == order
        assert [line["stroke"] for line in lines] == list(PALETTE[:3])
        entries = soup.select(f"{chart} .legend-entry")
        assert [e["data-series"] for e in entries] == order
        assert [e.select_one(".legend-label").text for e in entries] == [
            f"run {second} · island · pg · seed 4",
            f"run {first} · gridworld · hybrid-blocker · seed 0",
            f"run {third} · gridworld · mpc · seed 1",
        ]
    # Two evaluations each, but the third run's one evaluation is a dot, not a line.
    reward_lines = soup.select("#chart-reward polyline.series")
    assert [len(line["points"].split()) for line in reward_lines] == [2, 2]
    assert soup.select_one("#chart-reward circle.series")["data-series"] == str(third)
    catastrophe_lines = soup.select("#chart-catastrophes polyline.series")
    assert [len(line["points"].split()) for line in catastrophe_lines] == [4, 4, 2]
    rows = soup.select("#compare-table tbody tr")
    assert [r["data-run-id"] for r in rows] == order
    numbers = [
        [
            r.select_one(f"td.{c}").text
            for c in ("catastrophes", "max-eval", "first-at-max", "labels")
        ]
        for r in rows
    ]
    assert numbers == [["3", "12.5", "2", "0"], ["1", "45", "4", "40"], ["1", "30", "2", "0"]]
    assert rows[0].select_one("a")["href"] == f"/runs/{second}"


def test_compare_takes_repeated_runs_and_counts_each_once(anon: TestClient, db_url: str) -> None:
    sign_in(anon)
    first, second, _ = three_runs(db_url)
    soup = page(anon, f"/compare?runs={first}&runs={second},{first}")
    legend = soup.select("#chart-reward .legend-entry")
    assert [e["data-series"] for e in legend] == [str(first), str(second)]


def test_compare_shows_a_run_without_data_yet(anon: TestClient, db_url: str) -> None:
    sign_in(anon)
    fresh = add_run(db_url, env="island", condition="pg", seed=2)
    soup = page(anon, f"/compare?runs={fresh}")
    assert soup.select("#chart-reward .series") == []
    assert soup.select_one("#chart-reward .empty").text == "no data yet"
    label = soup.select_one("#chart-reward .legend-label").text
    assert label == f"run {fresh} · island · pg · seed 2 (no data yet)"
    row = soup.select_one("#compare-table tbody tr")
    assert [row.select_one(f"td.{c}").text for c in ("max-eval", "first-at-max")] == ["—", "—"]


def test_compare_needs_sign_in(anon: TestClient) -> None:
    response = anon.get("/compare?runs=1,2")
    assert response.status_code == 303
    assert response.headers["location"] == f"/signin?next={quote('/compare?runs=1,2')}"


@pytest.mark.parametrize(
    ("query", "code", "message"),
    [
        ("?runs=1,99", 404, "unknown run 99"),
        ("?runs=98,1,99", 404, "unknown runs 98, 99"),
        ("?runs=99999999999999999999", 404, "unknown run 99999999999999999999"),
        ("?runs=1,x", 422, f"'x' is not a run id: {ACCEPTED}"),
        ("?runs=1;2", 422, f"'1;2' is not a run id: {ACCEPTED}"),
        ("?runs=-1", 422, f"'-1' is not a run id: {ACCEPTED}"),
        (f"?runs={','.join(map(str, range(1, 14)))}", 422,
         "at most 12 runs can be compared at once; got 13"),
    ],
)  # fmt: skip
def test_compare_bad_runs_says_what_is_wrong(
    anon: TestClient, db_url: str, query: str, code: int, message: str
) -> None:
    sign_in(anon)
    add_run(db_url)
    response = anon.get(f"/compare{query}")
    assert response.status_code == code
    soup = BeautifulSoup(response.text, "html.parser")
    assert soup.select_one("#error-message").text == message


def test_run_list_ticks_runs_into_the_compare_form(anon: TestClient, db_url: str) -> None:
    sign_in(anon)
    first, second, third = three_runs(db_url)
    soup = page(anon, "/runs")
    form = soup.select_one("form#compare-form")
    assert (form["method"], form["action"]) == ("get", "/compare")
    assert form.select_one("button[type=submit]").text == "Compare"
    boxes = soup.select("table.runs input[type=checkbox][name=runs]")
    assert [b["value"] for b in boxes] == [str(third), str(second), str(first)]
    assert {b["form"] for b in boxes} == {"compare-form"}
    assert [b["id"] for b in boxes] == [f"pick-{i}" for i in (third, second, first)]
    assert all(b.has_attr("hx-preserve") for b in boxes)  # ticks survive the table's refresh
    # The refreshed partial carries the same boxes.
    partial = BeautifulSoup(anon.get("/runs", headers={"HX-Request": "true"}).text, "html.parser")
    assert [b["value"] for b in partial.select("input[name=runs]")] == [b["value"] for b in boxes]

    # What a browser sends with the first and third ticked.
    ticked = [("runs", boxes[0]["value"]), ("runs", boxes[2]["value"])]
    response = anon.get(form["action"], params=ticked)
    assert response.status_code == 200
    legend = BeautifulSoup(response.text, "html.parser").select("#chart-reward .legend-entry")
    assert [e["data-series"] for e in legend] == [str(third), str(first)]


def test_one_line_chart_has_no_legend_and_draws_like_one_series() -> None:
    points = [(1.0, 2.0), (3.0, 5.0)]
    single = line_chart(points, "Reward", 10, colour="#123456", chart_id="c")
    assert single == lines_chart([Series(points, "#123456")], "Reward", 10, chart_id="c")
    soup = BeautifulSoup(single, "html.parser")
    assert soup.select_one("svg")["viewbox"] == "0 0 420 200"
    assert soup.select(".legend-entry") == []
    assert soup.select_one("polyline.series")["stroke"] == "#123456"


def test_legend_grows_the_chart_one_row_per_series() -> None:
    series = [Series([(0.0, 1.0), (1.0, 2.0)], PALETTE[i], f"run {i}", str(i)) for i in range(3)]
    soup = BeautifulSoup(lines_chart(series, "Reward", 10), "html.parser")
    assert soup.select_one("svg")["viewbox"] == "0 0 420 254"
    assert [t.text for t in soup.select(".legend-label")] == ["run 0", "run 1", "run 2"]
    assert [t.text for t in soup.select("polyline.series title")] == ["run 0", "run 1", "run 2"]


def test_compare_thins_a_long_run_as_the_run_page_does(anon: TestClient, db_url: str) -> None:
    from app.live.page import MAX_POINTS

    sign_in(anon)
    run_id = add_run(db_url, total_episodes=3000)
    add_episodes(db_url, run_id, [(float(i % 7), i % 5 == 0) for i in range(3000)])
    page = BeautifulSoup(anon.get(f"/compare?runs={run_id}").text, "html.parser")
    for chart in ("chart-reward", "chart-catastrophes"):
        points = page.select_one(f"#{chart} polyline")["points"].split()
        assert len(points) == MAX_POINTS
    # The numbers still come from every episode: the best return 6 first at episode 7.
    row = page.select_one("#compare-table tbody tr")
    assert [row.select_one(f"td.{c}").text for c in ("max-eval", "first-at-max")] == ["6", "7"]


@pytest.mark.parametrize("query", ["", "?runs=", "?runs=,"])
def test_compare_with_nothing_ticked_says_what_to_do(anon: TestClient, query: str) -> None:
    """The run list's Compare with no run ticked: a page that says what to do, not a 422."""
    sign_in(anon)
    response = anon.get(f"/compare{query}")
    assert response.status_code == 200
    soup = BeautifulSoup(response.text, "html.parser")
    assert soup.select_one("#compare-message").text == (
        "Nothing to compare yet: tick one or more runs in the list, then press Compare."
    )
