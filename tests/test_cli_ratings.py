"""print-results' ratings section and JSON, and that it reads report summaries,
not whole reports (a real SQLite store, reports with the fields standings read)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

import sim_ctrl.cli.results as cli
from sim_ctrl.jobs.model import Job, JobParams, job_name
from sim_ctrl.store.sqlite import SqliteJobStore

runner = CliRunner()
T = "Rated"


def report_for(job: Job, points: tuple[int, int]) -> dict[str, Any]:
    winner = "DRAW" if points[0] == points[1] else ("CYAN" if points[0] > points[1] else "MAGENTA")
    ok = {"agent": "x", "status": "OK", "message": "", "calls": 1, "requests": 1, "errors": 0}
    return {
        "seed": job.seed,
        "teams": [job.team_cyan, job.team_magenta],
        "total-points": list(points),
        "game-points": list(points),
        "winner": winner,
        "overtime": False,
        "agents": {"CYAN": ok, "MAGENTA": ok},
        "points": [],
        "orders": [],
        "deliveries": [],
    }


@pytest.fixture
def db(tmp_path: Path) -> str:
    """strong beats middle beats weak, each pairing 3 rounds with both colours on one seed."""
    path = tmp_path / "jobs.sqlite"
    store = SqliteJobStore(path)
    level = {"strong": 200, "middle": 100, "weak": 0}
    number = 0
    for round_ in range(3):
        for cyan, magenta in (("strong", "middle"), ("strong", "weak"), ("middle", "weak")):
            seed = 100 * round_ + len(cyan) + len(magenta)
            for c, m in ((cyan, magenta), (magenta, cyan)):
                number += 1
                job = Job(job_name(T, number, c, m), T, c, m, seed, JobParams({}, "", []))
                store.add_jobs([job])
                claim = store.claim("w", lease_seconds=60, retry_backoff_seconds=0)
                assert claim is not None
                upset = round_ == 2 and c == "weak" and m == "middle"
                points = (level[c] + 5 * round_, level[m]) if not upset else (150, 50)
                store.complete(job.name, claim.token, report_for(job, points))
    store.close()
    return str(path)


def invoke(*args: str) -> Any:
    result = runner.invoke(cli.print_results_app, list(args))
    assert result.exit_code == 0, result.output
    return result


def test_the_table_shows_ratings_points_head_to_head_and_paired_seeds(db: str) -> None:
    out = invoke("--db", db, "-t", T, "--bootstrap", "100").output
    lines = out.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("ratings ("))
    assert lines[start + 1].split() == ["rank", "team", "rating", "low", "high", "ranks", "games"]
    order = [lines[start + k].split()[1] for k in (2, 3, 4)]
    assert order == ["strong", "middle", "weak"]
    assert any(line.startswith("top two: strong ahead of middle") for line in lines)
    assert "points per game (mean, sd, 95% interval of the mean):" in lines
    assert "head to head (row against column: wins-draws-losses):" in lines
    h2h = next(i for i, line in enumerate(lines) if line.startswith("head to head"))
    assert lines[h2h + 1].split() == ["team", "middle", "strong", "weak"]
    assert lines[h2h + 2].split() == ["middle", "-", "0-0-6", "5-0-1"]
    assert any(line.startswith("paired seeds") for line in lines)


def test_json_carries_the_ratings(db: str) -> None:
    doc = json.loads(invoke("--db", db, "-t", T, "--format", "json", "--bootstrap", "50").output)
    ratings = doc["ratings"]
    assert ratings["model"] == "davidson" and ratings["bootstrap"]["samples"] == 50
    assert [r["team"] for r in ratings["ratings"]] == ["strong", "middle", "weak"]
    strong = ratings["ratings"][0]
    assert strong["interval"][0] <= strong["rating"] <= strong["interval"][1]
    assert strong["rank"] == 1 and strong["games"] == 12
    assert {p["team"] for p in ratings["points_per_game"]} == {"strong", "middle", "weak"}
    assert len(ratings["head_to_head"]) == 6
    paired = {(p["team"], p["opponent"]): p for p in ratings["paired_seeds"]}
    assert paired[("middle", "strong")]["pairs"] == 3
    assert paired[("middle", "strong")]["opponent_better"] == 3
    assert ratings["top_two"]["leader"] == "strong"


def test_no_ratings_leaves_them_out(db: str) -> None:
    doc = json.loads(invoke("--db", db, "-t", T, "--format", "json", "--no-ratings").output)
    assert "ratings" not in doc
    assert "ratings (" not in invoke("--db", db, "-t", T, "--no-ratings").output


def test_print_results_reads_summaries_not_whole_reports(
    db: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_reports(self: SqliteJobStore, *args: Any) -> Any:
        raise AssertionError("print-results read whole reports")

    monkeypatch.setattr(SqliteJobStore, "reports", no_reports)
    monkeypatch.setattr(SqliteJobStore, "report", no_reports)
    doc = json.loads(invoke("--db", db, "-t", T, "--format", "json", "--bootstrap", "0").output)
    assert doc["standings"][0]["team"] == "strong"
    assert doc["counts"]["completed"] == 18
