"""Tournament standings and game rows: pure functions over jobs and their reports.

`collect(jobs, reports)` is what print-results calls: it decides, once, which
completed jobs have a usable report, and builds the standings, one row per
game, the state counts and the list of jobs whose result is not counted.
Nothing is dropped silently: a job that is pending, running, failed or
cancelled, or completed with a missing or unusable report, shows up in
`Results.not_counted` with its state, tries and last failure reason.

Scoring decisions (the issue leaves them to us):

- Points for and against are the report's `total-points` (the unclipped sum
  of every point entry, as the referee's report has them); wins, draws and
  losses come from the report's `winner`, which the game decides on the
  clipped `game-points` (rules §1.6). So a team can lose a game in which it
  scored more total points only if its opponent's clipped game points are
  higher; the table shows what each team really scored.
- A single-team game (magenta "") counts as a game for its team, with its
  points (`points_for`, `mean`, `max`) but as neither win, draw nor loss:
  the report names the lone team the winner, and counting that as a win
  would reward teams for the games they were scheduled alone. Such games
  are counted in `TeamStanding.solo`; nothing is added to points against.
- A team that plays both colours of one game (A-vs-A) gets both results.
- Standings are sorted by wins, then points for (both descending), then
  team name, so equal teams always print in the same order; equal teams
  share a rank, and a team with no counted game yet has no rank and comes last.

A report is counted only if it belongs to its job (same seed, same teams in
the same colours) and the fields the standings read are well formed
(`result_problem`); `invalid_reports` additionally runs the full schema
check `sim_ctrl.sim.report.validate_report` (slower: it walks the event log).
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from sim_ctrl.jobs.model import Job, JobState
from sim_ctrl.sim.report import validate_report
from sim_ctrl.store.records import UNREADABLE_REPORT

if TYPE_CHECKING:
    from sim_ctrl.store.base import JobStore

log = logging.getLogger(__name__)

COLOURS = ("CYAN", "MAGENTA")
WINNERS = ("CYAN", "MAGENTA", "DRAW")
DRAW = "DRAW"
FAULT_STATUSES = ("CRASHED", "TIMEOUT", "DISCONNECTED", "MISSING")
"""Agent statuses counted as faults of a team (OK and NONE are not faults:
NONE means the team had no agent to run, e.g. zero robots)."""
AGENT_STATUSES = ("OK", "NONE", *FAULT_STATUSES)

NO_REPORT = "no report stored"


@dataclass
class TeamStanding:
    """One team's line in the standings table.

    `games` counts every counted game of the team (head-to-head and solo);
    `mean` and `max` are over the team's own total points in those games.
    """

    team: str
    games: int = 0
    wins: int = 0
    draws: int = 0
    losses: int = 0
    solo: int = 0
    """Single-team games: counted in games and points, not in wins/draws/losses."""
    points_for: int = 0
    points_against: int = 0
    """The opponents' total points in head-to-head games."""
    max: int | None = None
    """Best total points in one game; None before the first counted game."""
    faults: dict[str, int] = field(default_factory=dict)
    """Counted games in which the team's agent ended CRASHED, TIMEOUT, DISCONNECTED
    or MISSING, by status. The game still counts: an agent fault is the team's problem."""
    not_counted: int = 0
    """Jobs of the team with no counted result (pending, running, failed, cancelled,
    or completed with an unusable report)."""

    @property
    def mean(self) -> float | None:
        """Mean total points per counted game; None before the first."""
        return self.points_for / self.games if self.games else None

    def to_dict(self) -> dict[str, Any]:
        return {
            "team": self.team,
            "games": self.games,
            "wins": self.wins,
            "draws": self.draws,
            "losses": self.losses,
            "solo": self.solo,
            "points_for": self.points_for,
            "points_against": self.points_against,
            "mean": None if self.mean is None else round(self.mean, 3),
            "max": self.max,
            "faults": dict(sorted(self.faults.items())),
            "not_counted": self.not_counted,
        }


@dataclass(frozen=True)
class GameRow:
    """One job as the individual-games table shows it, whatever its state."""

    job: str
    cyan: str
    magenta: str
    seed: int
    state: JobState
    tries: int
    max_tries: int
    score: tuple[int, int] | None = None
    """[cyan, magenta] total points, when the result is counted."""
    winner: str = ""
    """The winning team's name, "DRAW", or "" (no counted result, or a solo game)."""
    overtime: bool = False
    faults: dict[str, str] = field(default_factory=dict)
    """Colour -> agent status, for agents that did not end OK or NONE."""
    reasons: tuple[str, ...] = ()
    """Why each failed try failed, oldest first."""
    problem: str = ""
    """Why a completed job's result is not counted ("" when it is)."""

    @property
    def counted(self) -> bool:
        return self.state is JobState.COMPLETED and not self.problem

    @property
    def last_reason(self) -> str:
        """What to tell an operator about a job with no counted result."""
        if self.problem:
            return self.problem
        return self.reasons[-1] if self.reasons else ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "job": self.job,
            "cyan": self.cyan,
            "magenta": self.magenta,
            "seed": self.seed,
            "state": str(self.state),
            "tries": self.tries,
            "max_tries": self.max_tries,
            "score": None if self.score is None else list(self.score),
            "winner": self.winner,
            "overtime": self.overtime,
            "faults": dict(self.faults),
            "reasons": list(self.reasons),
            "problem": self.problem,
            "counted": self.counted,
        }


@dataclass(frozen=True)
class Requeued:
    """A completed job that print-results --requeue-invalid sent back to pending."""

    job: str
    reason: str
    done: bool
    """False when the store refused (the job was no longer completed)."""

    def to_dict(self) -> dict[str, Any]:
        return {"job": self.job, "reason": self.reason, "requeued": self.done}


@dataclass
class Results:
    """Everything print-results shows for one tournament (or some of its teams)."""

    standings: list[TeamStanding]
    games: list[GameRow]
    counts: dict[JobState, int]
    """Jobs per state (every state present), over the selected jobs."""
    problems: dict[str, str]
    """Completed job name -> why its report is not counted."""
    tournament: str = ""
    teams: list[str] | None = None
    """The team filter (None: every team)."""
    requeued: list[Requeued] = field(default_factory=list)

    @property
    def not_counted(self) -> list[GameRow]:
        return [row for row in self.games if not row.counted]

    def to_dict(self) -> dict[str, Any]:
        return {
            "tournament": self.tournament,
            "teams": self.teams,
            "requeued": [r.to_dict() for r in self.requeued],
            "counts": {str(state): n for state, n in self.counts.items()},
            "standings": [
                {"rank": rank, **s.to_dict()}
                for rank, s in zip(ranks(self.standings), self.standings, strict=True)
            ],
            "games": [g.to_dict() for g in self.games],
            "not_counted": [
                {"job": g.job, "state": str(g.state), "tries": g.tries, "reason": g.last_reason}
                for g in self.not_counted
            ],
            "invalid_reports": dict(self.problems),
        }


# ---- which reports count -----------------------------------------------------
def result_problem(job: Job, report: Any) -> str | None:
    """Why `report` cannot be counted as the result of the completed `job`, or None.

    Checks that the report belongs to the job (seed, team names in their
    colours) and that every field the standings read is well formed and
    consistent (the winner follows from the game points). Cheap: it does not
    walk the event log; `validate_report` does.
    """
    if report is None:
        return NO_REPORT
    if isinstance(report, Mapping) and UNREADABLE_REPORT in report:
        return str(report[UNREADABLE_REPORT])
    if not isinstance(report, Mapping):
        return f"report is a {type(report).__name__}, not a JSON object"
    teams = report.get("teams")
    expected = [job.team_cyan, job.team_magenta]
    if not (isinstance(teams, list) and len(teams) == 2 and all(isinstance(t, str) for t in teams)):
        return f"report field teams is {teams!r}, not two team names"
    if teams != expected:
        return f"report teams {teams} do not match the job's {expected}"
    seed = report.get("seed")
    if not _is_int(seed) or seed != job.seed:
        return f"report seed {seed!r} is not the job's seed {job.seed}"
    for key in ("total-points", "game-points"):
        value = report.get(key)
        if not (isinstance(value, list) and len(value) == 2 and all(_is_int(v) for v in value)):
            return f"report field {key} is {value!r}, not two integers"
    winner = report.get("winner")
    if winner not in WINNERS:
        return f"report winner {winner!r} is not one of {', '.join(WINNERS)}"
    if not isinstance(report.get("overtime"), bool):
        return f"report field overtime is {report.get('overtime')!r}, not true/false"
    agents = report.get("agents")
    if not isinstance(agents, Mapping):
        return f"report field agents is {agents!r}, not an object"
    for colour, agent in agents.items():
        status = agent.get("status") if isinstance(agent, Mapping) else None
        if colour not in COLOURS or status not in AGENT_STATUSES:
            return f"report agent {colour!r} has status {status!r}"
    expected_winner = _expected_winner(teams, report["game-points"])
    if winner != expected_winner:
        return (
            f"report winner {winner} does not follow from game-points "
            f"{report['game-points']} (expected {expected_winner})"
        )
    return None


def report_problems(
    jobs: Iterable[Job], reports: Mapping[str, Any], *, full: bool = False
) -> dict[str, str]:
    """Completed jobs whose report is not counted, with the reason, by job name.

    Args:
        jobs: the jobs to check; only completed ones are looked at.
        reports: reports by job name (`JobStore.reports`).
        full: also check each report against the published schema
            (`validate_report`; tens of milliseconds a report).
    """
    problems: dict[str, str] = {}
    for job in jobs:
        if job.status is not JobState.COMPLETED:
            continue
        report = reports.get(job.name)
        problem = result_problem(job, report)
        if problem is None and full and isinstance(report, Mapping):
            try:
                validate_report(dict(report))
            except ValueError as error:
                problem = str(error)
        if problem is not None:
            log.info("report of %s not counted: %s", job.name, problem)
            problems[job.name] = problem
    return problems


def invalid_reports(jobs: Iterable[Job], reports: Mapping[str, Any]) -> list[str]:
    """Names of completed jobs whose report is missing, belongs to another game,
    or fails `validate_report` (what print-results --requeue-invalid requeues)."""
    return sorted(report_problems(jobs, reports, full=True))


# ---- aggregation ---------------------------------------------------------------
def participating_teams(jobs: Iterable[Job]) -> list[str]:
    """Every team named in `jobs`, sorted."""
    return sorted({team for job in jobs for team in (job.team_cyan, job.team_magenta) if team})


def check_teams(jobs: Iterable[Job], teams: Iterable[str] | None) -> list[str]:
    """The teams to show: `teams` without repeats, or every participating team.

    Raises:
        ValueError: a team in `teams` plays in none of `jobs` (the message lists those that do).
    """
    known = participating_teams(jobs)
    if teams is None:
        return known
    selected = list(dict.fromkeys(teams))
    unknown = sorted(set(selected) - set(known))
    if unknown:
        raise ValueError(
            f"unknown team(s) {', '.join(unknown)}; teams in this tournament: "
            + (", ".join(known) or "none")
        )
    return selected


def select_jobs(jobs: Iterable[Job], teams: Iterable[str] | None) -> list[Job]:
    """The jobs in which at least one of `teams` plays (all jobs when teams is None)."""
    jobs = list(jobs)
    if teams is None:
        return jobs
    wanted = set(teams)
    return [job for job in jobs if {job.team_cyan, job.team_magenta} & wanted]


def standings(
    jobs: Sequence[Job],
    reports: Mapping[str, Any],
    teams: Iterable[str] | None = None,
    *,
    problems: Mapping[str, str] | None = None,
    checked: bool = False,
) -> list[TeamStanding]:
    """The standings of the teams in `jobs`, best first (see the module docstring).

    Args:
        jobs: the tournament's jobs, any states.
        reports: reports by job name; only those of completed jobs are read.
        teams: only these teams' lines (None: every participating team).
        problems: reports known to be unusable, by job name (e.g. from
            `report_problems(..., full=True)`); `result_problem` runs anyway,
            unless `checked`: `problems` is `report_problems` of these jobs.

    Raises:
        ValueError: a team in `teams` plays in none of `jobs`.
    """
    selected = check_teams(jobs, teams)
    problems = problems or {}
    table = {team: TeamStanding(team) for team in selected}
    for job in jobs:
        lines = [
            (i, table[t]) for i, t in enumerate((job.team_cyan, job.team_magenta)) if t in table
        ]
        if not lines:
            continue
        report: Any = reports.get(job.name)
        counted = _counted(job, report, problems, checked)
        for index, line in lines:
            if counted:
                _add_game(line, report, index, solo=not (job.team_cyan and job.team_magenta))
            else:
                line.not_counted += 1
    return sorted(table.values(), key=lambda s: (not s.games, -s.wins, -s.points_for, s.team))


def ranks(lines: Sequence[TeamStanding]) -> list[int | None]:
    """The rank of each line of sorted `standings`: 1 for the best; teams equal in
    wins and points share a rank (1, 1, 3); a team without a counted game has
    none (None): a tournament nobody has played yet ranks nobody."""
    result: list[int | None] = []
    previous: tuple[int, int] | None = None
    rank = 0
    for position, line in enumerate(lines, start=1):
        if not line.games:
            result.append(None)
            continue
        key = (line.wins, line.points_for)
        if key != previous:
            rank, previous = position, key
        result.append(rank)
    return result


def _add_game(line: TeamStanding, report: Mapping[str, Any], index: int, *, solo: bool) -> None:
    own = report["total-points"][index]
    line.games += 1
    line.points_for += own
    line.max = own if line.max is None else max(line.max, own)
    status = report["agents"].get(COLOURS[index], {}).get("status", "")
    if status in FAULT_STATUSES:
        line.faults[status] = line.faults.get(status, 0) + 1
    if solo:
        line.solo += 1
        return
    line.points_against += report["total-points"][1 - index]
    if report["winner"] == DRAW:
        line.draws += 1
    elif report["winner"] == COLOURS[index]:
        line.wins += 1
    else:
        line.losses += 1


def game_rows(
    jobs: Iterable[Job],
    reports: Mapping[str, Any],
    teams: Iterable[str] | None = None,
    *,
    problems: Mapping[str, str] | None = None,
    checked: bool = False,
) -> list[GameRow]:
    """One row per job (in the order given: the store sorts by name), every state.

    Args:
        jobs: the jobs.
        reports: reports by job name.
        teams: only games in which one of these teams plays.
        problems: reports known to be unusable, by job name (e.g. from
            `report_problems(..., full=True)`); `result_problem` runs anyway,
            unless `checked`: `problems` is `report_problems` of these jobs.
    """
    problems = problems or {}
    return [_row(job, reports.get(job.name), problems, checked) for job in select_jobs(jobs, teams)]


def _counted(job: Job, report: Any, problems: Mapping[str, str], checked: bool) -> bool:
    return (
        job.status is JobState.COMPLETED
        and job.name not in problems
        and (checked or result_problem(job, report) is None)
    )


def _row(job: Job, report: Any, problems: Mapping[str, str], checked: bool) -> GameRow:
    problem = ""
    if job.status is JobState.COMPLETED:
        problem = problems.get(job.name) or ("" if checked else result_problem(job, report)) or ""
    row = GameRow(
        job=job.name,
        cyan=job.team_cyan,
        magenta=job.team_magenta,
        seed=job.seed,
        state=job.status,
        tries=job.tries,
        max_tries=job.max_tries,
        reasons=tuple(f.reason for f in job.failures),
        problem=problem,
    )
    if not row.counted:
        return row
    cyan, magenta = report["total-points"]
    names = {"CYAN": job.team_cyan, "MAGENTA": job.team_magenta}
    solo = not (job.team_cyan and job.team_magenta)
    faults = {
        colour: agent["status"]
        for colour, agent in sorted(report["agents"].items())
        if agent["status"] in FAULT_STATUSES
    }
    winner = "" if solo else names.get(report["winner"], DRAW)
    return replace(
        row, score=(cyan, magenta), winner=winner, overtime=report["overtime"], faults=faults
    )


def count_states(jobs: Iterable[Job]) -> dict[JobState, int]:
    """Jobs per state, every state present (like `JobStore.counts`)."""
    counter = Counter(job.status for job in jobs)
    return {state: counter.get(state, 0) for state in JobState}


def summary(counts: Mapping[JobState, int], invalid: int = 0) -> list[str]:
    """One line per job state, completed first, zero counts included so the
    output always has the same shape; `invalid` completed jobs are not counted.

    Example: ["jobs: 12", "completed: 9 (1 not counted)", "pending: 1", ...]
    """
    total = sum(counts.values())
    completed = counts.get(JobState.COMPLETED, 0)
    lines = [f"jobs: {total}"]
    lines.append(f"completed: {completed}" + (f" ({invalid} not counted)" if invalid else ""))
    for state in (JobState.PENDING, JobState.RUNNING, JobState.FAILED, JobState.CANCELLED):
        lines.append(f"{state}: {counts.get(state, 0)}")
    return lines


def collect(
    jobs: Sequence[Job],
    reports: Mapping[str, Any],
    teams: Iterable[str] | None = None,
    *,
    full: bool = False,
) -> Results:
    """Standings, game rows, counts and report problems of `jobs`, checked once.

    Args:
        jobs: a tournament's jobs (`JobStore.list_jobs(tournament)`).
        reports: its reports (`JobStore.reports(tournament)`).
        teams: only these teams' standings and games.
        full: check every report against the schema too (see `report_problems`).

    Raises:
        ValueError: a team in `teams` plays in none of `jobs`.
    """
    teams = None if teams is None else list(teams)
    selected = select_jobs(jobs, teams)
    problems = report_problems(selected, reports, full=full)  # each report checked once
    return Results(
        standings=standings(jobs, reports, teams, problems=problems, checked=True),
        games=game_rows(selected, reports, problems=problems, checked=True),
        counts=count_states(selected),
        problems=problems,
    )


# ---- reading a store ------------------------------------------------------------
def tournament_results(
    store: JobStore,
    tournament: str,
    teams: Sequence[str] | None = None,
    *,
    validate: bool = False,
    requeue_invalid: bool = False,
) -> Results:
    """Read a tournament from `store` and `collect` its results (print-results).

    Args:
        store: the job store.
        tournament: the tournament's name (it must exist).
        teams: only these teams' standings and games (and requeues).
        validate: check every report against the full schema (reads the whole
            reports; otherwise only their summaries, `JobStore.summaries`).
        requeue_invalid: first send every selected completed job whose report is
            missing, foreign or fails the full schema back to pending
            (`JobStore.requeue`, which drops the report); the results are then
            read afresh and list those jobs as pending.

    Raises:
        ValueError: a team in `teams` plays in none of the tournament's jobs.
        StoreError: the store failed.
    """
    jobs = store.list_jobs(tournament)
    teams = None if teams is None else list(teams)
    check_teams(jobs, teams)  # fail on an unknown team before changing anything
    requeued: list[Requeued] = []
    if requeue_invalid:
        selected = [j for j in select_jobs(jobs, teams) if j.status is JobState.COMPLETED]
        reports = store.reports(tournament)
        for name, problem in report_problems(selected, reports, full=True).items():
            done = store.requeue(name, f"invalid report: {problem}")
            log.warning("%s %s: %s", "requeued" if done else "could not requeue", name, problem)
            requeued.append(Requeued(name, problem, done))
        if requeued:
            jobs = store.list_jobs(tournament)
    # The report summaries hold every field the standings read (sim_ctrl.store.summary);
    # only the full schema check needs the whole reports.
    reports = store.reports(tournament) if validate else store.summaries(tournament, brief=True)
    results = collect(jobs, reports, teams, full=validate)
    results.tournament = tournament
    results.teams = teams
    results.requeued = requeued
    return results


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _expected_winner(teams: list[str], game_points: list[int]) -> str:
    present = [colour for colour, team in zip(COLOURS, teams, strict=True) if team]
    if len(present) == 1:
        return present[0]  # a single-team game is won by its team (report.py)
    if not present or game_points[0] == game_points[1]:
        return DRAW
    return "CYAN" if game_points[0] > game_points[1] else "MAGENTA"
