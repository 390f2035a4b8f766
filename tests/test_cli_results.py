"""print-results, print-job-info, cancel-jobs and requeue-jobs through typer's CliRunner,
against a real SQLite store (and the Mongo store on mongomock) filled with real game reports."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

import sim_ctrl.cli.results as cli
from sim_ctrl.agents import make_agent
from sim_ctrl.jobs.model import Job, JobParams, JobState, TemplateParameter, job_name
from sim_ctrl.protocol.agent import Agent, Message
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.store.base import JobStore, open_store

runner = CliRunner()
T = "Cup"
SHORT = RulesConfig(production_time=300)
"""Short games keep the test fast and still give wins, draws and overtime."""


class Crasher(Agent):
    """Raises from `step` once the game clock passes 20 s."""

    name = "crasher"

    def step(self, now: float, messages: list[Message]) -> list[Message]:
        if now > 20.0:
            raise RuntimeError("agent bug")
        return []


def agent_for(team: str) -> Agent:
    return Crasher() if team == "crasher" else make_agent(team)


def make_job(number: int, cyan: str, magenta: str = "", tournament: str = T) -> Job:
    return Job(
        name=job_name(tournament, number, cyan, magenta),
        tournament=tournament,
        team_cyan=cyan,
        team_magenta=magenta,
        seed=500 + number,
        params=JobParams(
            parameter_vars={"team_name_cyan": cyan, "team_name_magenta": magenta},
            parameter_doc_yaml=f"team_name_cyan: {cyan}\nseed: {500 + number}\n",
            template_parameters=[TemplateParameter("sim-refbox.yaml.j2", {}, ["run-game"])],
        ),
    )


def play(job: Job) -> dict[str, Any]:
    def setup(team: str) -> TeamSetup | None:
        return TeamSetup(team, agent_for(team), agent_name=team) if team else None

    return Game(job.seed, setup(job.team_cyan), setup(job.team_magenta), SHORT).play()


def run_job(store: JobStore, job: Job, *actions: str, report: Any = None) -> None:
    """Add `job` and drive it like a runner: "complete", "fail:REASON" or "hold" (running).

    The store must hold no other claimable job (claims take the first by name).
    """
    store.add_jobs([job])
    for action in actions:
        claim = store.claim("w1", lease_seconds=3600.0, retry_backoff_seconds=0.0)
        assert claim is not None and claim.job.name == job.name
        if action == "complete":
            assert store.complete(job.name, claim.token, play(job) if report is None else report)
        elif action.startswith("fail:"):
            assert store.fail(job.name, claim.token, action.removeprefix("fail:")) is not None
        else:
            assert action == "hold"


@pytest.fixture(params=["sqlite", "mongomock"])
def db(request: pytest.FixtureRequest, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """A store URL for the commands; each command opens and closes it, as in real use."""
    if request.param == "sqlite":
        return f"sqlite://{tmp_path / 'jobs.sqlite'}"
    # mongomock:// is a fresh database per client: share one client between opens.
    from sim_ctrl.store.mongo import MongoJobStore

    shared = open_store("mongomock://")
    assert isinstance(shared, MongoJobStore)
    client = shared._client

    class KeepOpen(MongoJobStore):
        def close(self) -> None:  # the shared in-memory client must outlive one command
            pass

    def fake_open(url: str, *, create: bool = True) -> JobStore:
        if url == "mongomock://shared":
            return KeepOpen(client)
        return open_store(url, create=create)

    monkeypatch.setattr(cli, "open_store", fake_open)
    return "mongomock://shared"


@pytest.fixture
def store(db: str) -> Iterator[JobStore]:
    opened = cli.open_store(db)
    yield opened
    opened.close()


@pytest.fixture
def cup(store: JobStore) -> JobStore:
    """A tournament in every state: played, failed, running, retried, pending; plus another."""
    run_job(store, make_job(1, "greedy", "idle"), "complete")
    run_job(store, make_job(2, "idle", "crasher"), "complete")
    run_job(store, make_job(3, "crasher", "greedy"), "complete")
    run_job(store, make_job(4, "greedy", "crasher"), "fail:no pod", "fail:no pod", "fail:timeout")
    run_job(store, make_job(5, "idle", "greedy"), "hold")
    run_job(store, make_job(6, "greedy"), "complete")
    run_job(store, make_job(7, "crasher", "idle"), "fail:refbox died")
    run_job(store, make_job(8, "idle", "greedy"))
    run_job(store, make_job(1, "x", "y", tournament="Other"))
    return store


def invoke(app: Any, *args: str) -> Any:
    return runner.invoke(app, list(args))


def parse_table(lines: list[str]) -> list[dict[str, str]]:
    header = lines[0].split()
    return [
        dict(zip(header, line.split(maxsplit=len(header) - 1), strict=True)) for line in lines[1:]
    ]


def section(output: str, first_word: str) -> list[str]:
    """The block of lines starting with a line whose first word is `first_word`."""
    lines = output.splitlines()
    start = next(i for i, line in enumerate(lines) if line.split()[:1] == [first_word])
    end = next((i for i in range(start, len(lines)) if not lines[i].strip()), len(lines))
    return lines[start:end]


def expected(store: JobStore) -> dict[str, dict[str, int]]:
    """The standings recomputed from the stored reports, as plainly as possible."""
    out: dict[str, dict[str, int]] = {}
    for r in store.reports(T).values():
        for index, team in enumerate(r["teams"]):
            if not team:
                continue
            line = out.setdefault(
                team,
                dict.fromkeys(("games", "wins", "draws", "losses", "for", "against", "max"), 0),
            )
            own = r["total-points"][index]
            line["games"] += 1
            line["for"] += own
            line["max"] = max(line["max"], own) if line["games"] > 1 else own
            if all(r["teams"]):
                line["against"] += r["total-points"][1 - index]
                colour = ("CYAN", "MAGENTA")[index]
                key = (
                    "draws"
                    if r["winner"] == "DRAW"
                    else "wins"
                    if r["winner"] == colour
                    else "losses"
                )
                line[key] += 1
    return out


# ---- print-results ----------------------------------------------------------------
def test_default_output_standings_counts_and_unfinished_jobs(cup: JobStore, db: str) -> None:
    result = invoke(cli.print_results_app, "--tournament", T, "--db", db)
    assert result.exit_code == 0, result.output
    assert result.output.splitlines()[0] == "tournament Cup: 8 jobs, 4 counted"
    rows = parse_table(section(result.output, "rank"))
    want = expected(cup)
    assert [r["team"] for r in rows] == sorted(
        want, key=lambda t: (-want[t]["wins"], -want[t]["for"], t)
    )
    for row in rows:
        w = want[row["team"]]
        got = {
            k: int(row[k]) for k in ("games", "wins", "draws", "losses", "for", "against", "max")
        }
        assert got == w
    crasher = next(r for r in rows if r["team"] == "crasher")
    assert crasher["faults"] == "CRASHED:2" and crasher["not_counted"] == "2"
    assert section(result.output, "jobs:") == [
        "jobs: 8",
        "completed: 4",
        "pending: 2",
        "running: 1",
        "failed: 1",
        "cancelled: 0",
    ]
    assert section(result.output, "not")[0] == "not counted: 4"
    unfinished = parse_table(section(result.output, "not")[1:])
    assert [(r["job"], r["state"], r["tries"], r.get("reason", "")) for r in unfinished] == [
        ("Cup:000004:greedy-vs-crasher", "failed", "3/3", "timeout"),
        ("Cup:000005:idle-vs-greedy", "running", "1/3", "-"),
        ("Cup:000007:crasher-vs-idle", "pending", "1/3", "refbox died"),
        ("Cup:000008:idle-vs-greedy", "pending", "0/3", "-"),
    ]


def test_json_output_matches_the_stored_reports(cup: JobStore, db: str) -> None:
    result = invoke(cli.print_results_app, "-t", T, "--db", db, "--format", "json")
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    want = expected(cup)
    for line in doc["standings"]:
        w = want[line["team"]]
        names = {"points_for": "for", "points_against": "against"}
        keys = ("games", "wins", "draws", "losses", "points_for", "points_against", "max")
        assert {names.get(k, k): line[k] for k in keys} == w
        assert line["mean"] == pytest.approx(w["for"] / w["games"], abs=1e-3)
    assert doc["counts"] == {
        "pending": 2,
        "running": 1,
        "completed": 4,
        "failed": 1,
        "cancelled": 0,
    }
    assert [g["job"] for g in doc["games"]] == [j.name for j in cup.list_jobs(T)]
    assert [g["job"] for g in doc["not_counted"]] == [
        "Cup:000004:greedy-vs-crasher",
        "Cup:000005:idle-vs-greedy",
        "Cup:000007:crasher-vs-idle",
        "Cup:000008:idle-vs-greedy",
    ]
    assert doc["tournament"] == T and doc["teams"] is None and doc["invalid_reports"] == {}


def test_teams_prints_only_the_standings(cup: JobStore, db: str) -> None:
    result = invoke(cli.print_results_app, "-t", T, "--db", db, "--teams")
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[2].split()[0] == "rank"
    assert {r["team"] for r in parse_table(lines[2:])} == {"greedy", "idle", "crasher"}


def test_individual_games_lists_every_job(cup: JobStore, db: str) -> None:
    result = invoke(cli.print_results_app, "-t", T, "--db", db, "--individual-games")
    assert result.exit_code == 0, result.output
    rows = {r["job"]: r for r in parse_table(section(result.output, "job"))}
    assert list(rows) == [j.name for j in cup.list_jobs(T)]
    report = cup.report("Cup:000001:greedy-vs-idle")
    assert report is not None
    one = rows["Cup:000001:greedy-vs-idle"]
    assert one["score"] == "{}:{}".format(*report["total-points"])
    assert (one["cyan"], one["magenta"], one["state"], one["tries"]) == (
        "greedy",
        "idle",
        "completed",
        "1/3",
    )
    assert one["winner"] == {"CYAN": "greedy", "MAGENTA": "idle", "DRAW": "DRAW"}[report["winner"]]
    assert rows["Cup:000002:idle-vs-crasher"]["faults"] == "MAGENTA:CRASHED"
    assert (
        rows["Cup:000006:greedy"]["magenta"] == "-" and rows["Cup:000006:greedy"]["winner"] == "-"
    )
    assert rows["Cup:000004:greedy-vs-crasher"]["reason"] == "timeout"
    assert rows["Cup:000007:crasher-vs-idle"]["state"] == "pending"
    assert "pending: 2" in result.output  # the counts still follow
    assert "not counted:" not in result.output  # the games table already shows them


def test_team_filter(cup: JobStore, db: str) -> None:
    result = invoke(
        cli.print_results_app, "-t", T, "--db", db, "--individual-games", "--teams", "crasher"
    )
    assert result.exit_code == 0, result.output
    assert result.output.splitlines()[0] == "tournament Cup: 4 jobs, 2 counted (teams crasher)"
    assert [r["team"] for r in parse_table(section(result.output, "rank"))] == ["crasher"]
    assert [r["job"] for r in parse_table(section(result.output, "job"))] == [
        "Cup:000002:idle-vs-crasher",
        "Cup:000003:crasher-vs-greedy",
        "Cup:000004:greedy-vs-crasher",
        "Cup:000007:crasher-vs-idle",
    ]
    bad = invoke(cli.print_results_app, "-t", T, "--db", db, "crasher", "nobody")
    assert bad.exit_code == 2
    assert "unknown team(s) nobody; teams in this tournament: crasher, greedy, idle" in bad.stderr


def test_tournament_choice(cup: JobStore, db: str) -> None:
    unknown = invoke(cli.print_results_app, "-t", "Nope", "--db", db)
    assert unknown.exit_code == 2
    assert "unknown tournament 'Nope'; tournaments: Cup, Other" in unknown.stderr
    two = invoke(cli.print_results_app, "--db", db)
    assert (
        two.exit_code == 2 and "name one with --tournament; tournaments: Cup, Other" in two.stderr
    )


def test_the_only_tournament_is_the_default(store: JobStore, db: str) -> None:
    empty = invoke(cli.print_results_app, "--db", db)
    assert empty.exit_code == 2 and "no tournaments in the store" in empty.stderr
    run_job(store, make_job(1, "greedy", "idle"), "complete")
    result = invoke(cli.print_results_app, "--db", db)
    assert result.exit_code == 0, result.output
    assert result.output.startswith("tournament Cup: 1 jobs, 1 counted")


def test_requeue_invalid(store: JobStore, db: str) -> None:
    run_job(store, make_job(1, "greedy", "idle"), "complete")
    broken = play(make_job(2, "idle", "crasher"))
    broken["machines"] = broken["machines"][:2]  # the schema wants all twelve
    run_job(store, make_job(2, "idle", "crasher"), "complete", report=broken)
    swapped = play(make_job(3, "greedy", "idle"))
    swapped["teams"] = ["idle", "greedy"]
    run_job(store, make_job(3, "greedy", "idle"), "complete", report=swapped)

    # Without --validate only the report of the wrong game is caught; --validate finds both.
    plain = json.loads(invoke(cli.print_results_app, "--db", db, "--format", "json").stdout)
    assert plain["invalid_reports"] == {
        "Cup:000003:greedy-vs-idle": "report teams ['idle', 'greedy'] do not match the job's "
        "['greedy', 'idle']"
    }
    checked = invoke(cli.print_results_app, "--db", db, "--validate", "--format", "json")
    assert list(json.loads(checked.stdout)["invalid_reports"]) == [
        "Cup:000002:idle-vs-crasher",
        "Cup:000003:greedy-vs-idle",
    ]
    table = invoke(cli.print_results_app, "--db", db, "--validate")
    assert "completed: 3 (2 not counted)" in table.output
    rows = {r["job"]: r for r in parse_table(section(table.output, "not")[1:])}
    assert rows["Cup:000002:idle-vs-crasher"]["reason"].startswith(
        "invalid game report at machines"
    )
    assert rows["Cup:000002:idle-vs-crasher"]["state"] == "completed"

    result = invoke(cli.print_results_app, "--db", db, "--requeue-invalid")
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[0].startswith("requeued Cup:000002:idle-vs-crasher: invalid game report at ")
    assert lines[1].startswith("requeued Cup:000003:greedy-vs-idle: report teams ")
    assert lines[2] == "tournament Cup: 3 jobs, 1 counted"
    for name in ("Cup:000002:idle-vs-crasher", "Cup:000003:greedy-vs-idle"):
        job = store.get(name)
        assert job is not None and job.status is JobState.PENDING and store.report(name) is None
        assert job.failures[-1].reason.startswith("requeued: invalid report: ")
    assert "pending: 2" in result.output
    rows = {r["job"]: r for r in parse_table(section(result.output, "not")[1:])}
    assert rows["Cup:000003:greedy-vs-idle"]["state"] == "pending"
    assert rows["Cup:000003:greedy-vs-idle"]["reason"].startswith("requeued: invalid report: ")
    again = invoke(cli.print_results_app, "--db", db, "--requeue-invalid")
    assert again.output.startswith("tournament Cup: 3 jobs, 1 counted")


def test_store_errors_exit_1_and_bad_urls_exit_2(tmp_path: Path) -> None:
    folder = tmp_path / "a-folder"
    folder.mkdir()
    result = invoke(cli.print_results_app, "--db", str(folder))
    assert result.exit_code == 1
    assert result.stderr.startswith("print-results: cannot")
    bad = invoke(cli.print_results_app, "--db", "redis://localhost")
    assert bad.exit_code == 2 and "unsupported store URL" in bad.stderr


def test_db_from_the_environment(cup: JobStore, db: str) -> None:
    result = runner.invoke(cli.print_results_app, ["-t", "Other"], env={"SIM_CTRL_DB": db})
    assert result.exit_code == 0, result.output
    assert result.output.startswith("tournament Other: 1 jobs, 0 counted")


# ---- print-job-info ---------------------------------------------------------------
def test_job_info_of_a_completed_job(cup: JobStore, db: str) -> None:
    name = "Cup:000003:crasher-vs-greedy"
    result = invoke(cli.print_job_info_app, name, "--db", db)
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[:8] == [
        f"job: {name}",
        "tournament: Cup",
        "iteration: 0",
        "state: completed",
        "tries: 1/3",
        "seed: 503",
        "cyan: crasher",
        "magenta: greedy",
    ]
    assert "failures: 0" in lines
    assert "  team_name_cyan: crasher" in lines
    assert "  sim-refbox.yaml.j2 (sufficient containers: run-game)" in lines
    assert "parameter document (game.yaml.j2):" in lines and "  seed: 503" in lines
    report_at = lines.index("report:")
    assert lines[report_at + 1].startswith("  seed 503: crasher (CYAN) ")
    assert "CYAN: agent crasher [CRASHED]" in lines[report_at + 2]
    short = invoke(cli.print_job_info_app, name, "--db", db, "--no-params")
    assert "parameter document (game.yaml.j2):" not in short.output


def test_job_info_of_a_failed_job_lists_every_failure(cup: JobStore, db: str) -> None:
    result = invoke(cli.print_job_info_app, "Cup:000004:greedy-vs-crasher", "--db", db)
    assert result.exit_code == 0, result.output
    failures = section(result.output, "failures:")
    assert failures[0] == "failures: 3"
    assert [line.split(": ", 1)[1] for line in failures[1:4]] == ["no pod", "no pod", "timeout"]
    assert failures[1].startswith("  try 1 at 20") and " on w1: " in failures[1]
    assert "report:" not in result.output


def test_job_info_json(cup: JobStore, db: str) -> None:
    result = invoke(
        cli.print_job_info_app, "Cup:000001:greedy-vs-idle", "--db", db, "--format", "json"
    )
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["job"]["name"] == "Cup:000001:greedy-vs-idle" and doc["job"]["status"] == "completed"
    assert doc["report"] == cup.report("Cup:000001:greedy-vs-idle")
    assert doc["report_problem"] is None
    pending = json.loads(
        invoke(
            cli.print_job_info_app, "Cup:000008:idle-vs-greedy", "--db", db, "--format", "json"
        ).stdout
    )
    assert pending["report"] is None and pending["job"]["status"] == "pending"


def test_job_info_of_an_unknown_job(cup: JobStore, db: str) -> None:
    result = invoke(cli.print_job_info_app, "Cup:000099:a-vs-b", "--db", db)
    assert result.exit_code == 2
    assert (
        "no job named 'Cup:000099:a-vs-b'; Cup has 8 jobs, e.g. Cup:000001:greedy-vs-idle"
        in result.stderr
    )


# ---- cancel-jobs --------------------------------------------------------------------
def test_cancel_a_tournament(cup: JobStore, db: str) -> None:
    result = invoke(cli.cancel_jobs_app, "--tournament", T, "--db", db)
    assert result.exit_code == 0, result.output
    assert result.output.splitlines() == [
        "cancelled 2 pending job(s) of tournament Cup",
        "1 running job(s) keep running (only pending jobs are cancelled)",
    ]
    counts = cup.counts(T)
    assert (counts[JobState.CANCELLED], counts[JobState.PENDING], counts[JobState.RUNNING]) == (
        2,
        0,
        1,
    )
    assert cup.counts("Other")[JobState.PENDING] == 1
    shown = invoke(cli.print_results_app, "-t", T, "--db", db)
    assert "cancelled: 2" in shown.output
    rows = {r["job"]: r for r in parse_table(section(shown.output, "not")[1:])}
    assert rows["Cup:000008:idle-vs-greedy"]["state"] == "cancelled"


def test_cancel_named_jobs(cup: JobStore, db: str) -> None:
    result = invoke(
        cli.cancel_jobs_app, "Cup:000008:idle-vs-greedy", "Cup:000001:greedy-vs-idle", "--db", db
    )
    assert result.exit_code == 0, result.output
    assert result.output.splitlines() == [
        "cancelled 1 of 2 job(s)",
        "not pending, left as completed: Cup:000001:greedy-vs-idle",
    ]
    job = cup.get("Cup:000008:idle-vs-greedy")
    assert job is not None and job.status is JobState.CANCELLED


def test_cancel_refuses_bad_input(cup: JobStore, db: str) -> None:
    nothing = invoke(cli.cancel_jobs_app, "--db", db)
    assert nothing.exit_code == 2 and "name the jobs to cancel, or a --tournament" in nothing.stderr
    unknown = invoke(cli.cancel_jobs_app, "Cup:000008:idle-vs-greedy", "nope", "--db", db)
    assert unknown.exit_code == 2 and "no such job(s): nope; nothing cancelled" in unknown.stderr
    foreign = invoke(cli.cancel_jobs_app, "-t", "Other", "Cup:000008:idle-vs-greedy", "--db", db)
    assert foreign.exit_code == 2 and "not in tournament Other: Cup:000008" in foreign.stderr
    job = cup.get("Cup:000008:idle-vs-greedy")
    assert job is not None and job.status is JobState.PENDING
    other = invoke(cli.cancel_jobs_app, "-t", "Nope", "--db", db)
    assert other.exit_code == 2 and "unknown tournament 'Nope'" in other.stderr


# ---- requeue-jobs -------------------------------------------------------------------
def test_requeue_the_failed_jobs_of_a_tournament(cup: JobStore, db: str) -> None:
    result = invoke(cli.requeue_jobs_app, "--tournament", T, "--failed", "--db", db)
    assert result.exit_code == 0, result.output
    assert result.output.splitlines() == [
        "requeued Cup:000004:greedy-vs-crasher (was failed, 3/3 tries)",
        "requeued 1 of 1 job(s) of tournament Cup",
    ]
    job = cup.get("Cup:000004:greedy-vs-crasher")
    assert job is not None and job.status is JobState.PENDING and job.tries == 0
    assert [(f.attempt, f.reason) for f in job.failures] == [
        (1, "no pod"),
        (2, "no pod"),
        (3, "timeout"),
        (0, "requeued: requeue-jobs (was failed)"),
    ]
    assert cup.counts(T)[JobState.FAILED] == 0
    # Fresh tries: a runner claims it again (after the pending jobs before it by name).
    claimed = cup.claim("w2", tournament=T, lease_seconds=60.0, retry_backoff_seconds=0.0)
    assert claimed is not None and claimed.job.name == "Cup:000004:greedy-vs-crasher"
    assert claimed.job.tries == 1
    again = invoke(cli.requeue_jobs_app, "-t", T, "--failed", "--db", db)
    assert again.exit_code == 0, "nothing to do is not an error (as for cancel-jobs)"
    assert "no failed jobs in tournament Cup: nothing to requeue" in again.output


def test_requeue_named_jobs_failed_or_completed(cup: JobStore, db: str) -> None:
    """Named jobs may be completed (their report is dropped) or failed; with
    --failed as well, each job is requeued once."""
    completed, failed = "Cup:000001:greedy-vs-idle", "Cup:000004:greedy-vs-crasher"
    assert cup.report(completed) is not None
    result = invoke(cli.requeue_jobs_app, "-t", T, "--failed", completed, failed, "--db", db)
    assert result.exit_code == 0, result.output
    assert result.output.splitlines() == [
        "requeued Cup:000001:greedy-vs-idle (was completed, 1/3 tries)",
        "requeued Cup:000004:greedy-vs-crasher (was failed, 3/3 tries)",
        "requeued 2 of 2 job(s) of tournament Cup",
    ]
    for name in (completed, failed):
        job = cup.get(name)
        assert job is not None and job.status is JobState.PENDING and job.tries == 0
    assert cup.report(completed) is None
    assert completed not in cup.reports(T)
    assert cup.counts(T)[JobState.COMPLETED] == 3


def test_requeue_refuses_bad_input_and_changes_nothing(cup: JobStore, db: str) -> None:
    before = {job.name: (job.status, job.tries) for job in cup.list_jobs()}
    cases = [
        (["-t", T], "name the jobs to requeue, or pass --failed or --cancelled"),
        (["-t", "Nope", "--failed"], "unknown tournament 'Nope'; tournaments: Cup, Other"),
        (
            ["-t", T, "Cup:000004:greedy-vs-crasher", "nope"],
            "no such job(s): nope; nothing requeued",
        ),
        (
            ["-t", "Other", "Cup:000004:greedy-vs-crasher"],
            "not in tournament Other: Cup:000004:greedy-vs-crasher; nothing requeued",
        ),
        (
            ["-t", T, "--failed", "Cup:000005:idle-vs-greedy", "Cup:000008:idle-vs-greedy"],
            "not failed, cancelled or completed: Cup:000005:idle-vs-greedy (running), "
            "Cup:000008:idle-vs-greedy (pending); nothing requeued",
        ),
    ]
    for args, message in cases:
        result = invoke(cli.requeue_jobs_app, *args, "--db", db)
        assert result.exit_code == 2, (args, result.output)
        assert result.stderr == f"requeue-jobs: {message}\n", args
    missing = invoke(cli.requeue_jobs_app, "--failed", "--db", db)
    assert missing.exit_code == 2 and "--tournament" in missing.output
    assert {job.name: (job.status, job.tries) for job in cup.list_jobs()} == before


# ---- console scripts ---------------------------------------------------------------
@pytest.mark.parametrize(
    ("main", "name"),
    [
        (cli.print_results_main, "print-results"),
        (cli.print_job_info_main, "print-job-info"),
        (cli.cancel_jobs_main, "cancel-jobs"),
        (cli.requeue_jobs_main, "requeue-jobs"),
    ],
)
def test_console_scripts(
    main: Any, name: str, monkeypatch: pytest.MonkeyPatch, capsys: Any
) -> None:
    monkeypatch.setattr(sys, "argv", [name, "--help"])
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code == 0
    assert f"Usage: {name}" in capsys.readouterr().out


def test_read_only_commands_do_not_create_a_store(tmp_path: Path) -> None:
    """print-results on a store that does not exist says so and leaves no file behind."""
    missing = tmp_path / "nothing-here" / "jobs.sqlite"
    commands = (
        cli.print_results_app,
        cli.print_job_info_app,
        cli.cancel_jobs_app,
        cli.requeue_jobs_app,
    )
    for command in commands:
        args = ["--db", str(missing)]
        args += ["T:000001:A-vs-B"] if command is cli.print_job_info_app else []
        args += ["--tournament", "T"] if command is cli.cancel_jobs_app else []
        args += ["--tournament", "T", "--failed"] if command is cli.requeue_jobs_app else []
        result = runner.invoke(command, args)
        assert result.exit_code == 2, result.output
        assert "no job store at" in result.output
    assert not missing.exists() and not missing.parent.exists()
