"""`print-results`, `print-job-info`, `cancel-jobs` and `requeue-jobs`: reading and
pruning a tournament.

Thin commands (STYLE rule 7): each opens the store named by `--db`
(`SIM_CTRL_DB`, default an SQLite file in the user's data directory), calls
one library function (`sim_ctrl.results.standings.tournament_results`, the
store's `get`/`report`, `cancel`, `requeue`) and prints plain-text tables
(`sim_ctrl.results.format`) or JSON (`--format json`). Each is its own
console script (`print_results_main` ...).

Exit codes: 0 printed (also when the tournament has failed or pending jobs:
they are listed, never dropped); 1 the store failed (`StoreError`); 2 bad
input: no such tournament, team or job (the message lists what exists), a
bad store URL or conflicting options. Nothing to cancel or requeue is not
an error (0).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer

from sim_ctrl.cli.app import console_command, documented
from sim_ctrl.cli.options import DbOption, FormatOption, OutputFormat, resolve_db
from sim_ctrl.config import HTML_REPLAYS, RATING_BOOTSTRAP_SAMPLES
from sim_ctrl.errors import PermanentError, StoreError
from sim_ctrl.jobs.model import Job, JobState
from sim_ctrl.results import format as fmt
from sim_ctrl.results.standings import Results, result_problem, summary, tournament_results
from sim_ctrl.sim.report import summary_lines, validate_report
from sim_ctrl.store.base import JobStore, open_store
from sim_ctrl.store.records import REQUEUEABLE_STATES, UNREADABLE_REPORT

log = logging.getLogger(__name__)

EXIT_STORE = 1
EXIT_USAGE = 2


def _usage_error(command: str, message: str) -> NoReturn:
    typer.echo(f"{command}: {message}", err=True)
    raise typer.Exit(EXIT_USAGE)


@contextmanager
def _store(db: str | None, command: str) -> Iterator[JobStore]:
    """Open the store; a StoreError exits 1, a bad URL 2, and the store is closed."""
    url = resolve_db(db)
    try:
        store = open_store(url, create=False)
    except PermanentError as error:
        _usage_error(command, str(error))
    except StoreError as error:
        typer.echo(f"{command}: {error}", err=True)
        raise typer.Exit(EXIT_STORE) from error
    try:
        yield store
    except StoreError as error:
        typer.echo(f"{command}: {error}", err=True)
        raise typer.Exit(EXIT_STORE) from error
    finally:
        store.close()


def _tournament(store: JobStore, name: str | None, command: str, db: str | None) -> str:
    """The tournament to read: `name`, or the store's only tournament."""
    known = store.tournaments()
    if name is None:
        if len(known) == 1:
            return known[0]
        if not known:
            _usage_error(command, f"no tournaments in the store {resolve_db(db)}")
        _usage_error(command, f"name one with --tournament; tournaments: {', '.join(known)}")
    if name not in known:
        listed = ", ".join(known) if known else "none"
        _usage_error(command, f"unknown tournament {name!r}; tournaments: {listed}")
    return name


def _dump(doc: Any) -> None:
    typer.echo(json.dumps(doc, indent=1, sort_keys=False))


# ---- print-results -------------------------------------------------------------------
@documented(
    exit_codes={
        0: "printed (also when jobs are failed or pending: they are listed)",
        1: "the store failed",
        2: "bad input: no such tournament, team or job (the message lists what exists), "
        "a bad store URL",
    },
    examples=[
        "print-results --tournament Cup",
        "print-results -t Cup --individual-games --format json",
        "print-results -t Cup --requeue-invalid greedy",
        "print-results -t Cup --html site/  # then open site/index.html",
        "print-results -t Cup --html site/ --replays 500",
    ],
)
def print_results(
    tournament: Annotated[
        str | None,
        typer.Option(
            "--tournament",
            "-t",
            help="Tournament to report on (default: the store's only tournament).",
            show_default=False,
        ),
    ] = None,
    teams: Annotated[
        bool, typer.Option("--teams", help="Print only the standings of the participating teams.")
    ] = False,
    individual_games: Annotated[
        bool,
        typer.Option(
            "--individual-games", help="Print every game: score, winner, state and tries."
        ),
    ] = False,
    requeue_invalid: Annotated[
        bool,
        typer.Option(
            "--requeue-invalid",
            help="Send completed games whose report is missing or invalid back to pending.",
        ),
    ] = False,
    validate: Annotated[
        bool,
        typer.Option(
            "--validate",
            help="Check every report against the full report schema "
            "(slower; --requeue-invalid always does).",
        ),
    ] = False,
    ratings: Annotated[
        bool,
        typer.Option(
            "--ratings/--no-ratings",
            help="Rate the teams (Bradley-Terry with draws, bootstrap intervals), with "
            "points per game, head-to-head and paired-seed comparisons.",
        ),
    ] = True,
    bootstrap: Annotated[
        int, typer.Option("--bootstrap", min=0, help="Resamples behind the rating intervals.")
    ] = RATING_BOOTSTRAP_SAMPLES,
    html: Annotated[
        Path | None,
        typer.Option(
            "--html",
            help="Also write a report site into this folder: standings, ratings, plots, "
            "every game and a replay of the first --replays games (index.html).",
            show_default=False,
        ),
    ] = None,
    replays: Annotated[
        int,
        typer.Option(
            "--replays",
            min=0,
            help="With --html: write a replay of at most this many games (the first "
            "counted ones, ~200 KB each); the others are listed without one.",
        ),
    ] = HTML_REPLAYS,
    output: FormatOption = OutputFormat.TABLE,
    db: DbOption = None,
    team: Annotated[
        list[str] | None,
        typer.Argument(
            metavar="TEAM", help="Only these teams' standings and games.", show_default=False
        ),
    ] = None,
) -> None:
    """Print a tournament's standings, ratings, games and unfinished jobs (README.md)."""
    command = "print-results"
    with _store(db, command) as store:
        name = _tournament(store, tournament, command, db)
        try:
            results = tournament_results(
                store, name, team or None, validate=validate, requeue_invalid=requeue_invalid
            )
        except ValueError as error:
            _usage_error(command, str(error))
    # numpy (ratings) is imported here, not with the CLI: `sim-ctrl play` never rates.
    from sim_ctrl.results.ratings import from_rows, rate, text_lines

    rated = rate(from_rows(results.games), team or None, samples=bootstrap) if ratings else None
    if html is not None:
        from sim_ctrl.cli.view import write_tournament_site

        write_tournament_site(command, db, html, results, rated, replays)
    if output is OutputFormat.JSON:
        doc = results.to_dict()
        if rated is not None:
            doc["ratings"] = rated.to_dict()
        _dump(doc)
        return
    lines = results_text(results, teams=teams, individual_games=individual_games)
    if rated is not None and not (teams or individual_games):
        at = lines.index("") + 1 + len(fmt.standings_table(results.standings))
        lines[at:at] = ["", *text_lines(rated)]
    for line in lines:
        typer.echo(line)


def results_text(results: Results, *, teams: bool, individual_games: bool) -> list[str]:
    """The table output: standings (unless only --individual-games), games
    (with --individual-games), the state counts and the jobs not counted
    (unless --teams)."""
    lines: list[str] = []
    for r in results.requeued:
        verb = "requeued" if r.done else "could not requeue (no longer completed)"
        lines.append(f"{verb} {r.job}: {r.reason}")
    counted = sum(1 for g in results.games if g.counted)
    heading = f"tournament {results.tournament}: {len(results.games)} jobs, {counted} counted"
    if results.teams:
        heading += f" (teams {', '.join(results.teams)})"
    lines.append(heading)
    if teams or not individual_games:
        lines += ["", *fmt.standings_table(results.standings)]
    if individual_games:
        lines += ["", *fmt.games_table(results.games)]
    if not teams:
        lines += ["", *summary(results.counts, invalid=len(results.problems))]
        not_counted = results.not_counted
        if not_counted and not individual_games:
            lines += ["", f"not counted: {len(not_counted)}", *fmt.not_counted_table(not_counted)]
    return lines


# ---- print-job-info ------------------------------------------------------------------
@documented(
    exit_codes={
        0: "printed (also when jobs are failed or pending: they are listed)",
        1: "the store failed",
        2: "bad input: no such tournament, team or job (the message lists what exists), "
        "a bad store URL",
    },
    examples=[
        "print-job-info Cup:000001:greedy-vs-pddl",
        "print-job-info --format json --no-params Cup:000002:pddl-vs-greedy",
    ],
)
def print_job_info(
    name: Annotated[str, typer.Argument(metavar="NAME", help="Job name, e.g. T:000007:A-vs-B.")],
    params: Annotated[
        bool,
        typer.Option("--params/--no-params", help="Print the rendered parameter document."),
    ] = True,
    output: FormatOption = OutputFormat.TABLE,
    db: DbOption = None,
) -> None:
    """Print everything about one job: state, tries, failures, teams, parameters, report."""
    command = "print-job-info"
    with _store(db, command) as store:
        job = store.get(name)
        if job is None:
            tournament = name.split(":", 1)[0]
            hint = ""
            if tournament in store.tournaments():
                jobs = store.list_jobs(tournament)
                hint = f"; {tournament} has {len(jobs)} jobs, e.g. {jobs[0].name}" if jobs else ""
            _usage_error(command, f"no job named {name!r}{hint}")
        report = store.report(name) if job.status is JobState.COMPLETED else None
    problem = _report_problem(job, report)
    if output is OutputFormat.JSON:
        readable = report if report is None or UNREADABLE_REPORT not in report else None
        _dump({"job": job.to_doc(), "report": readable, "report_problem": problem})
        return
    for line in job_info_text(job, report, problem, params=params):
        typer.echo(line)


def _report_problem(job: Job, report: dict[str, Any] | None) -> str | None:
    if job.status is not JobState.COMPLETED:
        return None
    problem = result_problem(job, report)
    if problem is None:
        try:
            validate_report(report)  # type: ignore[arg-type]  # checked not None above
        except ValueError as error:
            problem = str(error)
    return problem


def job_info_text(
    job: Job, report: dict[str, Any] | None, problem: str | None, *, params: bool
) -> list[str]:
    rows: list[tuple[str, Any]] = [
        ("job", job.name),
        ("tournament", job.tournament),
        ("iteration", job.iteration),
        ("state", str(job.status)),
        ("tries", f"{job.tries}/{job.max_tries}"),
        ("seed", job.seed),
        ("cyan", job.team_cyan),
        ("magenta", job.team_magenta),
        ("template", job.template),
        ("created", fmt.timestamp(job.created_at)),
        ("updated", fmt.timestamp(job.updated_at)),
    ]
    if job.status is JobState.RUNNING or job.claimed_by:
        rows.append(("claimed by", job.claimed_by))
    if job.lease_expires:
        rows.append(("lease until", fmt.timestamp(job.lease_expires)))
    lines = [f"{key}: {fmt.EMPTY if value in ('', None) else value}" for key, value in rows]
    lines.append(f"failures: {len(job.failures)}")
    for f in job.failures:
        who = f" on {f.worker}" if f.worker else ""
        lines.append(f"  try {f.attempt} at {fmt.timestamp(f.at)}{who}: {f.reason}")
    lines.append("parameter vars:")
    lines += [f"  {key}: {value}" for key, value in sorted(job.params.parameter_vars.items())]
    lines.append(f"manifests: {len(job.params.template_parameters)}")
    for t in job.params.template_parameters:
        sufficient = ", ".join(t.sufficient_containers) or fmt.EMPTY
        lines.append(f"  {t.template} (sufficient containers: {sufficient})")
    if params:
        lines.append(f"parameter document ({job.template}):")
        lines += [f"  {line}" for line in job.params.parameter_doc_yaml.rstrip().splitlines()]
    if job.status is JobState.COMPLETED:
        lines.append("report:")
        if problem is not None:
            lines.append(f"  not counted: {problem}")
        if report is not None and problem is None:
            lines += [f"  {line}" for line in summary_lines(report)]
            for colour, agent in sorted(report["agents"].items()):
                if agent.get("status") not in ("OK", "NONE") and agent.get("message"):
                    lines.append(f"  {colour} agent {agent['status']}: {agent['message']}")
    return lines


# ---- cancel-jobs ---------------------------------------------------------------------
@documented(
    exit_codes={
        0: "cancelled (also when nothing was pending)",
        1: "the store failed",
        2: "bad input: no such tournament or job, a job of another tournament; "
        "nothing was cancelled",
    },
    examples=["cancel-jobs --tournament Cup", "cancel-jobs Cup:000003:idle-vs-greedy"],
)
def cancel_jobs(
    names: Annotated[
        list[str] | None,
        typer.Argument(metavar="NAME", help="Jobs to cancel.", show_default=False),
    ] = None,
    tournament: Annotated[
        str | None,
        typer.Option(
            "--tournament",
            "-t",
            help="Cancel every pending job of this tournament (with NAMEs: only those, "
            "and they must belong to it).",
            show_default=False,
        ),
    ] = None,
    db: DbOption = None,
) -> None:
    """Cancel pending jobs; running, completed and failed jobs are left as they are."""
    command = "cancel-jobs"
    if not names and tournament is None:
        _usage_error(command, "name the jobs to cancel, or a --tournament")
    with _store(db, command) as store:
        if tournament is not None:
            tournament = _tournament(store, tournament, command, db)
        if not names:
            assert tournament is not None
            before = store.counts(tournament)
            cancelled = store.cancel(tournament=tournament)
            typer.echo(f"cancelled {cancelled} pending job(s) of tournament {tournament}")
            if before[JobState.RUNNING]:
                typer.echo(
                    f"{before[JobState.RUNNING]} running job(s) keep running "
                    "(only pending jobs are cancelled)"
                )
            return
        jobs = {name: store.get(name) for name in dict.fromkeys(names)}
        unknown = [n for n, j in jobs.items() if j is None]
        if unknown:
            _usage_error(command, f"no such job(s): {', '.join(unknown)}; nothing cancelled")
        if tournament is not None:
            foreign = [n for n, j in jobs.items() if j is not None and j.tournament != tournament]
            if foreign:
                _usage_error(
                    command,
                    f"not in tournament {tournament}: {', '.join(foreign)}; nothing cancelled",
                )
        cancelled = store.cancel(names=list(jobs), tournament=tournament)
        typer.echo(f"cancelled {cancelled} of {len(jobs)} job(s)")
        for name, job in jobs.items():
            if job is not None and job.status is not JobState.PENDING:
                typer.echo(f"not pending, left as {job.status}: {name}")


# ---- requeue-jobs --------------------------------------------------------------------
REQUEUEABLE = REQUEUEABLE_STATES


@documented(
    exit_codes={
        0: "requeued (also when there was nothing to requeue)",
        1: "the store failed",
        2: "bad input: no such tournament or job, a job that is pending or running; "
        "nothing was requeued",
    },
    examples=[
        "requeue-jobs --tournament Cup --failed",
        "requeue-jobs -t Cup --cancelled Cup:000004:greedy-vs-idle",
    ],
)
def requeue_jobs(
    tournament: Annotated[
        str, typer.Option("--tournament", "-t", help="Tournament of the jobs.", show_default=False)
    ],
    names: Annotated[
        list[str] | None,
        typer.Argument(
            metavar="NAME",
            help="Failed, cancelled or completed jobs of the tournament to requeue "
            "(a completed job's report is dropped).",
            show_default=False,
        ),
    ] = None,
    failed: Annotated[
        bool, typer.Option("--failed", help="Requeue every failed job of the tournament.")
    ] = False,
    cancelled: Annotated[
        bool, typer.Option("--cancelled", help="Requeue every cancelled job of the tournament.")
    ] = False,
    db: DbOption = None,
) -> None:
    """Send failed, cancelled (or completed) jobs back to pending with fresh tries.

    Earlier failures stay on record, with a note of the requeue. Nothing is
    requeued unless every named job exists, belongs to the tournament and is
    failed, cancelled or completed. Nothing to requeue is not an error (exit 0).
    """
    command = "requeue-jobs"
    if not names and not failed and not cancelled:
        _usage_error(command, "name the jobs to requeue, or pass --failed or --cancelled")
    with _store(db, command) as store:
        tournament = _tournament(store, tournament, command, db)
        selected: dict[str, Job] = {}
        wanted = [s for s, on in ((JobState.FAILED, failed), (JobState.CANCELLED, cancelled)) if on]
        if wanted:
            selected.update((j.name, j) for j in store.list_jobs(tournament, wanted))
        named = {name: store.get(name) for name in dict.fromkeys(names or [])}
        unknown = [n for n, j in named.items() if j is None]
        if unknown:
            _usage_error(command, f"no such job(s): {', '.join(unknown)}; nothing requeued")
        foreign = [n for n, j in named.items() if j is not None and j.tournament != tournament]
        if foreign:
            _usage_error(
                command, f"not in tournament {tournament}: {', '.join(foreign)}; nothing requeued"
            )
        stuck = [f"{n} ({j.status})" for n, j in named.items() if j and j.status not in REQUEUEABLE]
        if stuck:
            _usage_error(
                command,
                f"not failed, cancelled or completed: {', '.join(stuck)}; nothing requeued",
            )
        selected.update((n, j) for n, j in named.items() if j is not None)
        if not selected:
            which = " or ".join(str(state) for state in wanted)
            typer.echo(f"no {which} jobs in tournament {tournament}: nothing to requeue")
            return
        done = 0
        for name, job in sorted(selected.items()):
            if store.requeue(name, f"requeue-jobs (was {job.status})"):
                done += 1
                typer.echo(f"requeued {name} (was {job.status}, {job.tries}/{job.max_tries} tries)")
            else:
                typer.echo(f"could not requeue {name}: no longer failed, cancelled or completed")
        typer.echo(f"requeued {done} of {len(selected)} job(s) of tournament {tournament}")


# ---- console scripts -----------------------------------------------------------------
print_results_app, print_results_main = console_command(print_results, "print-results")
print_job_info_app, print_job_info_main = console_command(print_job_info, "print-job-info")
cancel_jobs_app, cancel_jobs_main = console_command(cancel_jobs, "cancel-jobs")
requeue_jobs_app, requeue_jobs_main = console_command(requeue_jobs, "requeue-jobs")
