"""Standings and game rows (sim_ctrl.results.standings) on jobs and reports built here
and on real reports of in-process games."""

from __future__ import annotations

import copy
import json
from typing import Any

import pytest

from sim_ctrl.agents import make_agent
from sim_ctrl.jobs.model import Failure, Job, JobParams, JobState, job_name
from sim_ctrl.protocol.agent import Agent, Message
from sim_ctrl.results import format as fmt
from sim_ctrl.results.standings import (
    NO_REPORT,
    GameRow,
    TeamStanding,
    collect,
    count_states,
    game_rows,
    invalid_reports,
    ranks,
    report_problems,
    result_problem,
    standings,
    summary,
)
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.game import Game, TeamSetup

T = "Cup"


def job(
    number: int,
    cyan: str,
    magenta: str = "",
    *,
    state: JobState = JobState.COMPLETED,
    tries: int = 1,
    failures: tuple[str, ...] = (),
) -> Job:
    return Job(
        name=job_name(T, number, cyan, magenta),
        tournament=T,
        team_cyan=cyan,
        team_magenta=magenta,
        seed=1000 + number,
        params=JobParams({}, "", []),
        status=state,
        tries=tries,
        failures=[Failure(i + 1, reason, 1.0e9 + i) for i, reason in enumerate(failures)],
    )


def report(
    j: Job,
    total: tuple[int, int],
    game: tuple[int, int] | None = None,
    *,
    winner: str | None = None,
    statuses: tuple[str, str] = ("OK", "OK"),
) -> dict[str, Any]:
    """The fields the standings read, consistent like a real report."""
    game_points = list(game) if game is not None else [max(0, p) for p in total]
    teams = [j.team_cyan, j.team_magenta]
    if winner is None:
        if not j.team_magenta:
            winner = "CYAN"
        elif game_points[0] == game_points[1]:
            winner = "DRAW"
        else:
            winner = "CYAN" if game_points[0] > game_points[1] else "MAGENTA"
    agents = {
        colour: {"agent": "x", "status": status}
        for colour, status, team in zip(("CYAN", "MAGENTA"), statuses, teams, strict=True)
        if team
    }
    return {
        "seed": j.seed,
        "teams": teams,
        "total-points": list(total),
        "game-points": game_points,
        "winner": winner,
        "overtime": game_points[0] == game_points[1],
        "agents": agents,
    }


def by_team(lines: list[TeamStanding]) -> dict[str, TeamStanding]:
    return {line.team: line for line in lines}


# ---- a constructed round robin ---------------------------------------------------
@pytest.fixture
def league() -> tuple[list[Job], dict[str, dict[str, Any]]]:
    """A, B, C: two rounds, both colours; one pending, one failed, one solo game."""
    games = [
        (job(1, "A", "B"), (50, 20)),  # A wins
        (job(2, "B", "C"), (30, 30)),  # draw
        (job(3, "C", "A"), (10, 70)),  # A wins
        (job(4, "B", "A"), (40, 35)),  # B wins
        (job(5, "C", "B"), (0, 25)),  # B wins
        (job(6, "A", "C"), (15, 15)),  # draw
        (job(7, "C"), (44, 0)),  # solo game of C
    ]
    jobs = [j for j, _ in games]
    reports = {j.name: report(j, total) for j, total in games}
    jobs.append(job(8, "A", "C", state=JobState.PENDING, tries=1, failures=("refbox died",)))
    jobs.append(
        job(9, "B", "C", state=JobState.FAILED, tries=3, failures=("no pod", "no pod", "timeout"))
    )
    return jobs, reports


def test_wins_draws_losses_points_mean_and_max(league: Any) -> None:
    jobs, reports = league
    table = by_team(standings(jobs, reports))
    a, b, c = table["A"], table["B"], table["C"]
    assert (a.games, a.wins, a.draws, a.losses, a.solo) == (4, 2, 1, 1, 0)
    assert (a.points_for, a.points_against, a.max) == (50 + 70 + 35 + 15, 20 + 10 + 40 + 15, 70)
    assert a.mean == pytest.approx(170 / 4)
    assert (b.games, b.wins, b.draws, b.losses) == (4, 2, 1, 1)
    assert (b.points_for, b.points_against, b.max) == (20 + 30 + 40 + 25, 50 + 30 + 35 + 0, 40)
    # C: four head-to-head games plus its solo game, which counts points only.
    assert (c.games, c.wins, c.draws, c.losses, c.solo) == (5, 0, 2, 2, 1)
    assert (c.points_for, c.points_against, c.max) == (30 + 10 + 0 + 15 + 44, 30 + 70 + 25 + 15, 44)
    assert c.mean == pytest.approx(99 / 5)
    # The pending and the failed job are not counted, but each team knows about them.
    assert (a.not_counted, b.not_counted, c.not_counted) == (1, 1, 2)


def test_sorted_by_wins_then_points_for_then_name(league: Any) -> None:
    jobs, reports = league
    # A and B have two wins each; A has more points (170 > 115).
    assert [s.team for s in standings(jobs, reports)] == ["A", "B", "C"]
    tied = [job(1, "Y", "X"), job(2, "X", "Y"), job(3, "Z", "W")]
    tied_reports = {
        tied[0].name: report(tied[0], (10, 0)),
        tied[1].name: report(tied[1], (10, 0)),
        tied[2].name: report(tied[2], (5, 5)),
    }
    assert [s.team for s in standings(tied, tied_reports)] == ["X", "Y", "W", "Z"]


def test_winner_from_the_report_points_from_total_points() -> None:
    # Unclipped totals -5 : 0 are clipped to 0 : 0 game points, a draw (rules §1.6).
    j = job(1, "A", "B")
    table = by_team(standings([j], {j.name: report(j, (-5, 0), (0, 0))}))
    assert (table["A"].draws, table["A"].points_for, table["A"].max) == (1, -5, -5)
    assert (table["B"].draws, table["B"].points_against) == (1, -5)


def test_team_filter(league: Any) -> None:
    jobs, reports = league
    assert [s.team for s in standings(jobs, reports, ["C", "A"])] == ["A", "C"]
    rows = game_rows(jobs, reports, ["A"])
    assert [r.job for r in rows] == [
        "Cup:000001:A-vs-B",
        "Cup:000003:C-vs-A",
        "Cup:000004:B-vs-A",
        "Cup:000006:A-vs-C",
        "Cup:000008:A-vs-C",
    ]
    with pytest.raises(ValueError, match=r"unknown team\(s\) D; teams in this tournament: A, B, C"):
        standings(jobs, reports, ["A", "D"])
    results = collect(jobs, reports, ["A"])
    assert results.counts[JobState.PENDING] == 1 and results.counts[JobState.FAILED] == 0
    assert sum(results.counts.values()) == 5


def test_single_team_game_counts_points_but_no_result(league: Any) -> None:
    jobs, reports = league
    (row,) = [r for r in game_rows(jobs, reports) if r.job == "Cup:000007:C"]
    assert (row.score, row.winner, row.counted) == ((44, 0), "", True)
    assert fmt.score_text(row) == "44"


def test_failed_and_pending_jobs_are_listed_never_dropped(league: Any) -> None:
    jobs, reports = league
    results = collect(jobs, reports)
    assert [(r.job, r.state, r.tries, r.last_reason) for r in results.not_counted] == [
        ("Cup:000008:A-vs-C", JobState.PENDING, 1, "refbox died"),
        ("Cup:000009:B-vs-C", JobState.FAILED, 3, "timeout"),
    ]
    assert len(results.games) == len(jobs)
    assert summary(results.counts) == [
        "jobs: 9",
        "completed: 7",
        "pending: 1",
        "running: 0",
        "failed: 1",
        "cancelled: 0",
    ]
    doc = json.loads(json.dumps(results.to_dict()))
    assert [g["job"] for g in doc["not_counted"]] == ["Cup:000008:A-vs-C", "Cup:000009:B-vs-C"]
    assert doc["counts"]["failed"] == 1
    assert doc["standings"][0] == {
        "rank": 1,
        "team": "A",
        "games": 4,
        "wins": 2,
        "draws": 1,
        "losses": 1,
        "solo": 0,
        "points_for": 170,
        "points_against": 85,
        "mean": 42.5,
        "max": 70,
        "faults": {},
        "not_counted": 1,
    }


def test_a_team_with_no_counted_game_is_still_listed() -> None:
    jobs = [job(1, "A", "B", state=JobState.RUNNING), job(2, "A", "B", state=JobState.CANCELLED)]
    table = by_team(standings(jobs, {}))
    assert (table["A"].games, table["A"].mean, table["A"].max, table["A"].not_counted) == (
        0,
        None,
        None,
        2,
    )
    lines = fmt.standings_table(list(table.values()))
    # No counted game: no rank (a tournament nobody has played ranks nobody).
    assert lines[1].split() == ["-", "A", "0", "0", "0", "0", "0", "0", "0", "-", "-", "2", "-"]
    assert lines[2].split()[0] == "-"


def test_ranks_are_shared_by_equal_teams_and_missing_without_games() -> None:
    j1, j2 = job(1, "A", "B"), job(2, "C", "D")
    reports = {j1.name: report(j1, (10, 10)), j2.name: report(j2, (10, 10))}
    jobs = [j1, j2, job(3, "E", "F", state=JobState.PENDING)]
    lines = standings(jobs, reports)
    assert [(line.team, rank) for line, rank in zip(lines, ranks(lines), strict=True)] == [
        ("A", 1),
        ("B", 1),
        ("C", 1),
        ("D", 1),
        ("E", None),
        ("F", None),
    ]


def test_agent_faults_are_counted_and_the_game_still_counts() -> None:
    j1, j2 = job(1, "A", "B"), job(2, "B", "A")
    reports = {
        j1.name: report(j1, (0, 30), statuses=("CRASHED", "OK")),
        j2.name: report(j2, (12, 0), statuses=("OK", "MISSING")),
    }
    a = by_team(standings([j1, j2], reports))["A"]
    assert (a.games, a.losses, a.faults) == (2, 2, {"CRASHED": 1, "MISSING": 1})
    rows = game_rows([j1, j2], reports)
    assert [r.faults for r in rows] == [{"CYAN": "CRASHED"}, {"MAGENTA": "MISSING"}]
    assert [r.winner for r in rows] == ["B", "B"]


@pytest.mark.parametrize(
    ("change", "problem"),
    [
        (lambda r: None, NO_REPORT),
        (lambda r: {**r, "teams": ["B", "A"]}, "report teams ['B', 'A'] do not match"),
        (lambda r: {**r, "seed": 5}, "report seed 5 is not the job's seed 1001"),
        (lambda r: {**r, "total-points": [1]}, "total-points is [1], not two integers"),
        (lambda r: {**r, "game-points": [1, True]}, "game-points is [1, True]"),
        (lambda r: {**r, "winner": "NOBODY"}, "report winner 'NOBODY' is not one of"),
        (lambda r: {**r, "winner": "MAGENTA"}, "does not follow from game-points [50, 20]"),
        (lambda r: {**r, "agents": {"CYAN": {"status": "??"}}}, "status '??'"),
        (lambda r: [r], "report is a list"),
    ],
)
def test_a_report_that_does_not_fit_its_job_is_not_counted(change: Any, problem: str) -> None:
    j, other = job(1, "A", "B"), job(2, "A", "B")
    reports = {j.name: change(report(j, (50, 20))), other.name: report(other, (0, 9))}
    if reports[j.name] is None:
        del reports[j.name]
    assert problem in (result_problem(j, reports.get(j.name)) or "")
    results = collect([j, other], reports)
    assert problem in results.problems[j.name]
    assert [r.job for r in results.not_counted] == [j.name]
    assert results.not_counted[0].last_reason == results.problems[j.name]
    a = by_team(results.standings)["A"]
    assert (a.games, a.losses, a.points_for, a.not_counted) == (1, 1, 0, 1)
    assert (
        summary(results.counts, invalid=len(results.problems))[1] == "completed: 2 (1 not counted)"
    )


# ---- real reports of in-process games -------------------------------------------------
class Crasher(Agent):
    """Raises from `step` once the game clock passes 20 s."""

    name = "crasher"

    def step(self, now: float, messages: list[Message]) -> list[Message]:
        if now > 20.0:
            raise RuntimeError("agent bug")
        return []


SHORT = RulesConfig(production_time=300)
"""Short games keep the test fast and still give wins, draws and overtime."""


def play(j: Job, agents: dict[str, Agent | None]) -> dict[str, Any]:
    def setup(team: str) -> TeamSetup | None:
        return TeamSetup(team, agents[team], agent_name=team) if team else None

    return Game(j.seed, setup(j.team_cyan), setup(j.team_magenta), SHORT).play()


@pytest.fixture(scope="module")
def played() -> tuple[list[Job], dict[str, dict[str, Any]]]:
    schedule = [
        job(1, "greedy", "idle"),
        job(2, "idle", "greedy"),
        job(3, "greedy", "crasher"),
        job(4, "crasher", "greedy"),
        job(5, "idle", "crasher"),
        job(6, "greedy"),
        job(7, "greedy", "idle"),
    ]
    reports = {}
    for j in schedule:
        agents: dict[str, Agent | None] = {
            "greedy": make_agent("greedy"),
            "idle": make_agent("idle"),
            "crasher": Crasher(),
        }
        reports[j.name] = play(j, agents)
    return schedule, reports


def expected_standings(jobs: list[Job], reports: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Recomputed from the reports in the plainest way, as a cross-check."""
    out: dict[str, dict[str, Any]] = {}
    for j in jobs:
        r = reports[j.name]
        for index, team in enumerate(r["teams"]):
            if not team:
                continue
            line = out.setdefault(team, {"W": 0, "D": 0, "L": 0, "for": [], "against": 0})
            line["for"].append(r["total-points"][index])
            if all(r["teams"]):
                line["against"] += r["total-points"][1 - index]
                colour = ("CYAN", "MAGENTA")[index]
                key = "D" if r["winner"] == "DRAW" else "W" if r["winner"] == colour else "L"
                line[key] += 1
    return out


def test_standings_of_real_games_match_the_reports(played: Any) -> None:
    jobs, reports = played
    assert invalid_reports(jobs, reports) == []
    expected = expected_standings(jobs, reports)
    lines = standings(jobs, reports)
    assert {s.team for s in lines} == {"greedy", "idle", "crasher"}
    for s in lines:
        e = expected[s.team]
        assert (s.wins, s.draws, s.losses) == (e["W"], e["D"], e["L"])
        assert (s.games, s.points_for, s.points_against) == (
            len(e["for"]),
            sum(e["for"]),
            e["against"],
        )
        assert s.max == max(e["for"])
    keys = [(-s.wins, -s.points_for, s.team) for s in lines]
    assert keys == sorted(keys)
    greedy, crasher = by_team(lines)["greedy"], by_team(lines)["crasher"]
    assert greedy.solo == 1 and greedy.wins >= 4  # greedy scores; idle and crasher do not
    assert crasher.faults == {"CRASHED": 3} and crasher.games == 3


def test_game_rows_of_real_games(played: Any) -> None:
    jobs, reports = played
    rows = {r.job: r for r in game_rows(jobs, reports)}
    for j in jobs:
        r, rep = rows[j.name], reports[j.name]
        assert r.score == tuple(rep["total-points"]) and r.counted
        assert r.overtime == rep["overtime"]
    assert rows["Cup:000003:greedy-vs-crasher"].faults == {"MAGENTA": "CRASHED"}
    assert rows["Cup:000001:greedy-vs-idle"].winner == "greedy"
    assert rows["Cup:000006:greedy"].winner == ""


def test_invalid_reports_need_the_full_schema_check(played: Any) -> None:
    jobs, reports = played
    reports = dict(reports)
    broken = copy.deepcopy(reports["Cup:000002:idle-vs-greedy"])
    broken["machines"] = broken["machines"][:3]  # fine for the standings, not for the schema
    reports["Cup:000002:idle-vs-greedy"] = broken
    del reports["Cup:000005:idle-vs-crasher"]
    swapped = copy.deepcopy(reports["Cup:000007:greedy-vs-idle"])
    swapped["teams"] = ["idle", "greedy"]
    reports["Cup:000007:greedy-vs-idle"] = swapped
    pending = job(8, "idle", "greedy", state=JobState.PENDING)  # no report expected
    jobs = [*jobs, pending]
    assert invalid_reports(jobs, reports) == [
        "Cup:000002:idle-vs-greedy",
        "Cup:000005:idle-vs-crasher",
        "Cup:000007:greedy-vs-idle",
    ]
    cheap = report_problems(jobs, reports)
    assert set(cheap) == {"Cup:000005:idle-vs-crasher", "Cup:000007:greedy-vs-idle"}
    full = report_problems(jobs, reports, full=True)
    assert full["Cup:000002:idle-vs-greedy"].startswith("invalid game report at machines")
    assert full["Cup:000005:idle-vs-crasher"] == NO_REPORT


# ---- small pieces ----------------------------------------------------------------------
def test_count_states_has_every_state() -> None:
    counts = count_states([job(1, "A", "B", state=JobState.RUNNING)])
    assert counts == {s: int(s is JobState.RUNNING) for s in JobState}


def test_tables_align_and_split_back() -> None:
    rows = [
        GameRow("Cup:000001:A-vs-B", "A", "B", 1, JobState.COMPLETED, 1, 3, (120, 5), "A"),
        GameRow(
            "Cup:000002:Long-vs-B",
            "Long",
            "B",
            2,
            JobState.FAILED,
            3,
            3,
            reasons=("pod never scheduled",),
        ),
    ]
    lines = fmt.games_table(rows)
    assert lines[0].split() == list(fmt.GAMES_HEADER)
    assert lines[1].split() == [
        "Cup:000001:A-vs-B",
        "A",
        "B",
        "120:5",
        "A",
        "completed",
        "1/3",
        "-",
        "-",
    ]
    assert lines[2].split()[:8] == [
        "Cup:000002:Long-vs-B",
        "Long",
        "B",
        "-",
        "-",
        "failed",
        "3/3",
        "-",
    ]
    assert lines[2].endswith("pod never scheduled")
    # Every column starts at the same offset in every line.
    offset = lines[0].index("cyan")
    assert lines[1][offset:].startswith("A ") and lines[2][offset:].startswith("Long ")
    offset = lines[0].index("state")
    assert lines[1][offset:].startswith("completed") and lines[2][offset:].startswith("failed")
