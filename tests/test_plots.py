"""Plots (sim_ctrl.results.plots, series), delivery times and get-logs: the figures'
contents from plain data, and the commands against a real SQLite store with
real game reports."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import pytest
from matplotlib.figure import Figure
from typer.testing import CliRunner

import sim_ctrl.cli.plots as cli
from sim_ctrl.agents import make_agent
from sim_ctrl.jobs.model import Job, JobParams, job_name
from sim_ctrl.results import plots, series
from sim_ctrl.results.deliveries import as_csv, delivery_rows
from sim_ctrl.runner.job import game_namespace
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.store.sqlite import SqliteJobStore
from sim_ctrl.store.summary import summarize

runner = CliRunner()
T = "Plots"
RULES = RulesConfig(production_time=240)
"""Short games with a few deliveries each."""


def play(seed: int, cyan: str, magenta: str) -> dict[str, Any]:
    """A real short game; team "lazy" plays the idle agent, every other team greedy."""

    def setup(team: str) -> TeamSetup:
        agent = "idle" if team == "lazy" else "greedy"
        return TeamSetup(team, make_agent(agent), agent_name=agent)

    return Game(seed, setup(cyan), setup(magenta), RULES).play()


@pytest.fixture(scope="module")
def reports() -> list[tuple[int, str, str, dict[str, Any]]]:
    games = [(11, "ace", "lazy"), (11, "lazy", "ace"), (12, "ace", "bee"), (12, "bee", "ace")]
    return [(seed, cyan, magenta, play(seed, cyan, magenta)) for seed, cyan, magenta in games]


@pytest.fixture
def db(tmp_path: Path, reports: list[tuple[int, str, str, dict[str, Any]]]) -> str:
    path = tmp_path / "jobs.sqlite"
    store = SqliteJobStore(path)
    for number, (seed, cyan, magenta, report) in enumerate(reports, start=1):
        job = Job(job_name(T, number, cyan, magenta), T, cyan, magenta, seed, JobParams({}, "", []))
        store.add_jobs([job])
        claim = store.claim("w", lease_seconds=60, retry_backoff_seconds=0)
        assert claim is not None
        store.complete(job.name, claim.token, report)
    store.close()
    return str(path)


def texts(figure: Figure) -> list[str]:
    return [t.get_text() for ax in figure.axes for t in ax.texts]


# ---- the figures --------------------------------------------------------------------
def test_score_distributions_draw_one_box_per_team() -> None:
    figure = plots.score_distributions({"a": [10, 20, 30], "b": [5], "none": []})
    [ax, *_] = figure.axes
    assert [t.get_text() for t in ax.get_xticklabels()] == ["a", "b"]
    dots = [c for c in ax.collections if len(c.get_offsets())]
    assert sorted(len(c.get_offsets()) for c in dots) == [1, 3]


def test_ratings_plot_marks_each_interval() -> None:
    rows = [
        {"team": "a", "rating": 1600.0, "interval": [1550.0, 1650.0]},
        {"team": "b", "rating": 1400.0, "interval": [1300.0, 1450.0]},
    ]
    [ax] = plots.ratings(rows).axes
    assert [t.get_text() for t in ax.get_yticklabels()] == ["b", "a"]  # best at the top
    [line, *_] = ax.lines
    assert list(line.get_xdata()) == [1400.0, 1600.0]


def test_head_to_head_cells_show_the_records() -> None:
    records = [
        {"team": "a", "opponent": "b", "games": 4, "wins": 3, "draws": 1, "losses": 0},
        {"team": "b", "opponent": "a", "games": 4, "wins": 0, "draws": 1, "losses": 3},
    ]
    figure = plots.head_to_head(["a", "b"], records)
    assert sorted(texts(figure)) == ["0-1-3", "3-1-0"]
    image = figure.axes[0].images[0].get_array()
    assert image[0, 1] == pytest.approx(3.5 / 4) and image[1, 0] == pytest.approx(0.5 / 4)


def test_points_over_time_steps_through_each_entry(reports: list[Any]) -> None:
    summary = summarize(reports[0][3])
    curves = series.game_curves(summary)
    assert list(curves) == ["CYAN ace", "MAGENTA lazy"]
    cyan = curves["CYAN ace"]
    assert cyan[-1][1] == reports[0][3]["total-points"][0]
    [ax] = plots.points_over_time(curves, end=240.0, entries=series.game_entries(summary)).axes
    assert ax.get_xlim() == (0.0, 240.0)
    assert [line.get_label() for line in ax.get_lines()[:1]] == ["CYAN ace"]


def test_mean_curves_average_each_teams_games(reports: list[Any]) -> None:
    summaries = {str(k): summarize(r[3]) for k, r in enumerate(reports)}
    curves = series.mean_curves(summaries, step=10.0)
    ace = curves["ace (mean of 4)"]
    ace_totals = [r[3]["total-points"][0 if r[1] == "ace" else 1] for r in reports]
    end = max(r[3]["game-time-end"] for r in reports)
    assert ace[-1][0] >= end - 10.0
    assert ace[-1][1] == pytest.approx(sum(ace_totals) / 4)
    assert ace[0] == (0.0, 0.0)
    assert curves["lazy (mean of 2)"][-1][1] == 0.0


def test_order_rates_count_products_in_their_window(reports: list[Any]) -> None:
    summaries = {str(k): summarize(r[3]) for k, r in enumerate(reports)}
    rates = series.order_rates(summaries)
    requested = sum(o["quantity-requested"] for o in reports[0][3]["orders"])
    assert sum(asked for _, asked in rates["lazy"].values()) == 2 * requested
    assert sum(done for done, _ in rates["lazy"].values()) == 0
    in_window = sum(
        1
        for _, cyan, magenta, report in reports
        for d in report["deliveries"]
        if d["outcome"] == "in-window"
        and (cyan, magenta)[("CYAN", "MAGENTA").index(d["team"])] == "ace"
    )
    assert sum(done for done, _ in rates["ace"].values()) == in_window > 0
    figure = plots.order_success(rates)
    assert [t.get_text() for t in figure.axes[0].get_xticklabels()] == list(rates)


def test_save_by_suffix(tmp_path: Path) -> None:
    figure = plots.score_distributions({"a": [1, 2]})
    for suffix, magic in ((".png", b"\x89PNG"), (".svg", b"<?xml"), (".pdf", b"%PDF")):
        path = plots.save(figure, tmp_path / f"x{suffix}")
        assert path.read_bytes().startswith(magic)
    with pytest.raises(ValueError, match=r"\.png, \.svg or \.pdf"):
        plots.save(figure, tmp_path / "x.jpg")


def test_empty_data_still_makes_a_figure() -> None:
    for figure in (
        plots.score_distributions({}),
        plots.ratings([]),
        plots.head_to_head([], []),
        plots.points_over_time({}),
        plots.order_success({}),
        plots.delivery_times([]),
    ):
        assert "no " in " ".join(texts(figure))


# ---- delivery times -----------------------------------------------------------------------
def test_delivery_rows_match_the_reports(reports: list[Any]) -> None:
    _seed, cyan, magenta, report = reports[2]
    rows = delivery_rows({"job": summarize(report)})
    assert len(rows) == len(report["deliveries"]) > 0
    orders = {o["id"]: o for o in report["orders"]}
    for row, delivery in zip(
        rows, sorted(report["deliveries"], key=lambda d: d["game-time"]), strict=True
    ):
        assert row.game_time == pytest.approx(delivery["game-time"])
        assert row.team == (cyan if delivery["team"] == "CYAN" else magenta)
        assert (row.outcome, row.points, row.order) == (
            delivery["outcome"],
            delivery["points"],
            delivery["order"],
        )
        if delivery["order"] is not None:
            order = orders[delivery["order"]]
            assert row.complexity == order["complexity"]
            assert list(row.window or ()) == [float(v) for v in order["delivery-period"]]
    parsed = list(csv.DictReader(io.StringIO(as_csv(rows))))
    assert len(parsed) == len(rows) and parsed[0]["job"] == "job"


def test_get_delivery_times_table_csv_json_and_plot(
    db: str, tmp_path: Path, reports: list[Any]
) -> None:
    total = sum(len(r[3]["deliveries"]) for r in reports)
    table = runner.invoke(cli.get_delivery_times_app, ["--db", db, "-t", T])
    assert table.exit_code == 0, table.output
    assert table.output.splitlines()[0].split()[:4] == ["job", "team", "colour", "order"]
    assert len(table.output.splitlines()) == total + 1
    as_json = runner.invoke(cli.get_delivery_times_app, ["--db", db, "--format", "json", "ace"])
    rows = json.loads(as_json.output)
    assert rows and {r["team"] for r in rows} == {"ace"}
    picture = tmp_path / "d.png"
    out = runner.invoke(
        cli.get_delivery_times_app, ["--db", db, "--format", "csv", "--plot", str(picture)]
    )
    assert out.exit_code == 0 and picture.read_bytes().startswith(b"\x89PNG")
    assert out.stdout.splitlines()[0].startswith("job,team,colour,order")


def test_get_delivery_times_of_a_report_file(tmp_path: Path, reports: list[Any]) -> None:
    path = tmp_path / "game.json"
    path.write_text(json.dumps(reports[0][3]))
    out = runner.invoke(cli.get_delivery_times_app, ["--report", str(path), "--format", "json"])
    assert out.exit_code == 0, out.output
    assert len(json.loads(out.output)) == len(reports[0][3]["deliveries"])
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    out = runner.invoke(cli.get_delivery_times_app, ["--report", str(bad)])
    assert out.exit_code == 2 and "not a JSON game report" in out.output


# ---- plot-results -----------------------------------------------------------------------
def test_plot_results_all_writes_every_plot(db: str, tmp_path: Path) -> None:
    folder = tmp_path / "plots"
    out = runner.invoke(cli.plot_results_app, ["--db", db, "-o", str(folder), "--bootstrap", "20"])
    assert out.exit_code == 0, out.output
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["head-to-head.png", "orders.png", "points.png", "ratings.png", "scores.png"]
    assert all(p.stat().st_size > 5000 for p in folder.iterdir())


def test_plot_results_one_plot_and_one_game(db: str, tmp_path: Path) -> None:
    svg = tmp_path / "r.svg"
    out = runner.invoke(cli.plot_results_app, ["--db", db, "-p", "ratings", "-o", str(svg)])
    assert out.exit_code == 0, out.output
    assert "ace" in svg.read_text()
    game = tmp_path / "g.pdf"
    job = job_name(T, 3, "ace", "bee")
    out = runner.invoke(cli.plot_results_app, ["--db", db, "--job", job, "-o", str(game)])
    assert out.exit_code == 0, out.output
    assert game.read_bytes().startswith(b"%PDF")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["-p", "ratings", "-o", "x.jpg"], "name it .png, .svg or .pdf"),
        (["-o", "x.png"], "make -o x.png a folder"),
        (["--job", "nope", "-o", "x.png"], "no job named 'nope'"),
        (["-t", "Other", "-o", "d"], "unknown tournament 'Other'"),
        (["--job", "a", "--report", "b.json", "-o", "x.png"], "not both"),
        (["-p", "scores", "--report", "b.json", "-o", "x.png"], "needs a tournament"),
        (["-o", "d", "zed"], "unknown team(s) zed"),
    ],
)
def test_plot_results_bad_input_is_one_line(
    db: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args: list[str], message: str
) -> None:
    monkeypatch.chdir(tmp_path)
    out = runner.invoke(cli.plot_results_app, ["--db", db, *args])
    assert out.exit_code == 2, out.output
    assert message in out.output and len(out.output.strip().splitlines()) == 1


# ---- get-logs -------------------------------------------------------------------------------
def test_get_logs_prints_the_retained_logs(db: str, tmp_path: Path) -> None:
    job = job_name(T, 1, "ace", "lazy")
    base = tmp_path / "logs"
    folder = base / game_namespace(job, 1)
    (folder / "sim-refbox").mkdir(parents=True)
    (folder / "agent-cyan").mkdir()
    (folder / "sim-refbox" / "refbox.log").write_text("refbox line\n")
    (folder / "agent-cyan" / "agent.log").write_text("agent line\n")
    args = ["--db", db, "--logs-basedir", str(base), job]
    out = runner.invoke(cli.get_logs_app, args)
    assert out.exit_code == 0, out.output
    assert out.output.splitlines() == [
        "==> agent-cyan/agent <==",
        "agent line",
        "==> sim-refbox/refbox <==",
        "refbox line",
    ]
    one = runner.invoke(cli.get_logs_app, [*args, "-c", "sim-refbox/refbox"])
    assert one.output == "refbox line\n"
    listed = runner.invoke(cli.get_logs_app, [*args, "--list"])
    assert [line.split()[0] for line in listed.output.splitlines()] == [
        "agent-cyan/agent",
        "sim-refbox/refbox",
    ]
    missing = runner.invoke(cli.get_logs_app, [*args, "-c", "nope"])
    assert (
        missing.exit_code == 2
        and "containers: agent-cyan/agent, sim-refbox/refbox" in missing.output
    )
    none = runner.invoke(
        cli.get_logs_app, ["--db", db, "--logs-basedir", str(base), job, "--try", "2"]
    )
    assert none.exit_code == 2 and "--retain-logs" in none.output
