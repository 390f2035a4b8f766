"""`create-sim-job`, `create-tournament` and `update-jobs` (README.md):
put games into the work queue, and re-render pending ones after a template
change.

Thin commands (STYLE rule 7): parse, build the store and the renderer, call
one function of `sim_ctrl.jobs.tournament`, print. Each command is its own
console script (`create_sim_job_main`, ...) and the functions
`create_sim_job`, `create_tournament`, `update_jobs` can be registered on
the `sim-ctrl` app too. Exit codes: 0 done; 2 bad input (unknown team,
template error or a --template outside the templates folder, duplicate
tournament, bad store URL: nothing was stored);
1 the store failed.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer

from sim_ctrl.cli.app import console_command, documented, say
from sim_ctrl.cli.options import (
    DbOption,
    FormatOption,
    OutputFormat,
    TemplatesOption,
    resolve_db,
    resolve_templates,
)
from sim_ctrl.errors import PermanentError, SimCtrlError, TemplateError
from sim_ctrl.jobs import tournament as jobs
from sim_ctrl.jobs.model import Job
from sim_ctrl.jobs.render import NO_TEAM, PARAMETER_TEMPLATE, TemplateRenderer
from sim_ctrl.jobs.tournament import JobInputError
from sim_ctrl.store.base import JobStore, open_store

log = logging.getLogger(__name__)

EXIT_BAD_INPUT = 2
EXIT_STORE = 1

TemplateFileOption = Annotated[
    str,
    typer.Option(
        "--template",
        help=(
            "Parameter template: a file name in the templates folder (--templates), "
            "or a path to a file in that folder."
        ),
    ),
]
SeedOption = Annotated[int | None, typer.Option("--seed", help="Seed (default: random).")]
DebugOption = Annotated[
    bool, typer.Option("--debug", help="Print the rendered parameter document(s).")
]
DryRunOption = Annotated[
    bool, typer.Option("--dry-run", help="Render and check everything, store nothing.")
]


# ---- the commands ------------------------------------------------------------------
TeamCyanOption = Annotated[
    str | None,
    typer.Option(
        "--team-cyan", "--cyan", help="Cyan team (a team-<NAME>.j2 fragment).", show_default=False
    ),
]
TeamMagentaOption = Annotated[
    str,
    typer.Option("--team-magenta", "--magenta", help="Magenta team; none for a single-team game."),
]


def _one_tournament(positional: str | None, option: str | None) -> str:
    """TOURNAMENT or --tournament/-t: one of them, or both the same."""
    chosen = option or positional
    if not chosen or (option and positional and option != positional):
        raise typer.BadParameter(
            "name one tournament (TOURNAMENT or --tournament)", param_hint="TOURNAMENT"
        )
    return chosen


@documented(
    exit_codes={
        0: "created (or checked, with --dry-run)",
        1: "the store failed",
        2: "bad input: unknown team, template error, a tournament that does not exist "
        "without --new, bad store URL; nothing was stored",
    },
    examples=[
        "create-sim-job --team-cyan greedy --team-magenta pddl --new TestGame",
        "create-sim-job --team-cyan greedy --team-magenta none --seed 7 --debug --dry-run Cup",
    ],
)
def create_sim_job(
    tournament_arg: Annotated[
        str | None,
        typer.Argument(
            metavar="TOURNAMENT",
            help="Tournament the game belongs to (or --tournament; keep test games apart "
            "from real tournaments); an existing one gets one more game.",
            show_default=False,
        ),
    ] = None,
    team_cyan: TeamCyanOption = None,
    team_magenta: TeamMagentaOption = NO_TEAM,
    tournament: Annotated[
        str | None,
        typer.Option(
            "--tournament", "-t", help="The tournament (or TOURNAMENT).", show_default=False
        ),
    ] = None,
    template: TemplateFileOption = PARAMETER_TEMPLATE,
    seed: Annotated[
        int | None,
        typer.Option("--seed", help="Game seed: field, orders and every chance (default: random)."),
    ] = None,
    debug: DebugOption = False,
    dry_run: DryRunOption = False,
    new: Annotated[
        bool,
        typer.Option(
            "--new", help="Start TOURNAMENT if it does not exist (a typo is refused without it)."
        ),
    ] = False,
    output: FormatOption = OutputFormat.TABLE,
    db: DbOption = None,
    templates: TemplatesOption = None,
) -> None:
    """Create one game job and print its name (T:000001:A-vs-B)."""
    chosen = _one_tournament(tournament_arg, tournament)
    if team_cyan is None:
        raise typer.BadParameter("the cyan team is needed", param_hint="--team-cyan")
    with _errors("create-sim-job"):
        renderer, name = _renderer(template, templates)  # before the store: nothing created
        with _store(db) as store:
            if not new and not store.tournament_exists(chosen):
                known = ", ".join(store.tournaments()) or "none yet"
                raise JobInputError(
                    f"no tournament {chosen!r} (tournaments: {known}); "
                    "pass --new to start it, or fix the name"
                )
            job = jobs.create_sim_job(
                store,
                renderer,
                chosen,
                team_cyan,
                team_magenta,
                seed=seed,
                dry_run=dry_run,
                template=name,
            )
            if output is OutputFormat.JSON:
                typer.echo(
                    json.dumps({"dry_run": dry_run, "jobs": [_job_doc(job, debug)]}, indent=1)
                )
                return
            if debug:
                _print_parameters([job])
            typer.echo(job.name)
            if dry_run:
                say("dry run: nothing stored", err=True)


@documented(
    exit_codes={
        0: "created (or checked, with --dry-run)",
        1: "the store failed",
        2: "bad input: unknown team, template error, the tournament exists already, "
        "bad store URL; nothing was stored",
    },
    examples=[
        "create-tournament --name Cup --iterations 2 greedy pddl idle",
        "create-tournament -t Cup --seed 3 --time-per-game 1 --num-concurrent-games 2 "
        "--dry-run greedy idle",
    ],
)
def create_tournament(
    teams: Annotated[
        list[str],
        typer.Argument(
            metavar="TEAM...",
            help="The teams (two or more team-<NAME>.j2 fragments).",
            show_default=False,
        ),
    ],
    name: Annotated[
        str,
        typer.Option(
            "--name",
            "--tournament",
            "-t",
            help="Tournament name (must be new).",
            show_default=False,
        ),
    ],
    iterations: Annotated[
        int, typer.Option("--iterations", min=1, help="Rounds: each pairing plays twice a round.")
    ] = 1,
    shuffle: Annotated[
        bool, typer.Option("--shuffle", help="Random order of the games within each round.")
    ] = False,
    seed: Annotated[
        int | None,
        typer.Option(
            "--seed", help="Seed of the schedule: game seeds and order (default: random)."
        ),
    ] = None,
    time_per_game: Annotated[
        float | None,
        typer.Option(
            "--time-per-game",
            min=0.001,
            help="Minutes per game: print an estimated duration (default: no estimate).",
        ),
    ] = None,
    num_concurrent_games: Annotated[
        int,
        typer.Option("--num-concurrent-games", min=1, help="Games at a time, for the estimate."),
    ] = 1,
    template: TemplateFileOption = PARAMETER_TEMPLATE,
    debug: DebugOption = False,
    dry_run: DryRunOption = False,
    output: FormatOption = OutputFormat.TABLE,
    db: DbOption = None,
    templates: TemplatesOption = None,
) -> None:
    """Create a tournament: every pairing of the teams with both colours, N rounds.

    The two colour orders of a pairing in one round share a game seed, so both
    teams face the same field and orders. Nothing is stored unless every game
    renders and validates.
    """
    with _errors("create-tournament"):
        renderer, template_name = _renderer(template, templates)  # before the store
        with _store(db) as store:
            created = jobs.create_tournament(
                store,
                renderer,
                name,
                teams,
                iterations,
                shuffle=shuffle,
                seed=seed,
                dry_run=dry_run,
                template=template_name,
            )
            minutes = (
                None
                if time_per_game is None
                else jobs.estimate_duration(len(created), time_per_game, num_concurrent_games)
            )
            if output is OutputFormat.JSON:
                doc = {
                    "tournament": name,
                    "dry_run": dry_run,
                    "jobs": [_job_doc(job, debug) for job in created],
                    "estimated_minutes": minutes,
                }
                typer.echo(json.dumps(doc, indent=1))
                return
            if debug:
                _print_parameters(created)
            verb = "would create" if dry_run else "created"
            typer.echo(
                f"{verb} {len(created)} jobs in tournament {name}: "
                f"{created[0].name} … {created[-1].name}"
            )
            if minutes is not None:
                say(
                    f"estimated duration: {_duration(minutes)} ({len(created)} games of "
                    f"{time_per_game:g} min, {num_concurrent_games} at a time)"
                )
            if dry_run:
                say("dry run: nothing stored", err=True)


@documented(
    exit_codes={
        0: "updated, or nothing to update",
        1: "the store failed",
        2: "bad input: no such tournament, a template error; nothing was stored",
    },
    examples=["update-jobs Cup --dry-run", "update-jobs -t Cup"],
)
def update_jobs(
    tournament_arg: Annotated[
        str | None,
        typer.Argument(
            metavar="[TOURNAMENT]", help="Tournament (or --tournament).", show_default=False
        ),
    ] = None,
    tournament: Annotated[
        str | None,
        typer.Option(
            "--tournament",
            "-t",
            help="Tournament whose pending jobs to update (or TOURNAMENT).",
            show_default=False,
        ),
    ] = None,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="Show the differences, store nothing.")
    ] = False,
    db: DbOption = None,
    templates: TemplatesOption = None,
) -> None:
    """Re-render the pending jobs of a tournament after a change to game.yaml.j2
    or a team fragment, show the differences and store them.

    Manifest templates (*.yaml.j2) need no update: they are rendered when a job runs.
    """
    chosen = _one_tournament(tournament_arg, tournament)
    with _errors("update-jobs"), _store(db) as store:
        renderer = TemplateRenderer(resolve_templates(templates))
        changes = jobs.update_jobs(store, renderer, chosen, dry_run=dry_run)
        for _, diff in changes:
            typer.echo(diff, nl=False)
        if not changes:
            typer.echo(f"no pending job of {chosen} changed")
        else:
            verb = "would update" if dry_run else "updated"
            typer.echo(f"{verb} {len(changes)} pending job(s) of {chosen}")


def _job_doc(job: Job, debug: bool) -> dict[str, object]:
    doc: dict[str, object] = {
        "name": job.name,
        "tournament": job.tournament,
        "iteration": job.iteration,
        "seed": job.seed,
        "team_cyan": job.team_cyan,
        "team_magenta": job.team_magenta,
    }
    if debug:
        doc["parameter_document"] = job.params.parameter_doc_yaml
    return doc


# ---- console scripts -------------------------------------------------------------------
create_sim_job_app, create_sim_job_main = console_command(create_sim_job, "create-sim-job")
create_tournament_app, create_tournament_main = console_command(
    create_tournament, "create-tournament"
)
update_jobs_app, update_jobs_main = console_command(update_jobs, "update-jobs")


# ---- helpers -----------------------------------------------------------------------------
@contextmanager
def _errors(command: str) -> Iterator[None]:
    """Our errors as one line on stderr and an exit code (2 bad input, 1 store)."""
    try:
        yield
    except PermanentError as error:
        typer.echo(f"{command}: {error}", err=True)
        raise typer.Exit(EXIT_BAD_INPUT) from error
    except SimCtrlError as error:
        typer.echo(f"{command}: {error}", err=True)
        raise typer.Exit(EXIT_STORE) from error


@contextmanager
def _store(db: str | None) -> Iterator[JobStore]:
    store = open_store(resolve_db(db))
    try:
        yield store
    finally:
        store.close()


def _renderer(template: str, templates: Path | None) -> tuple[TemplateRenderer, str]:
    """The renderer and the parameter template's name in the templates folder.

    A plain name is looked up in the templates folder in use (--templates or
    the shipped folder). A path must lie in that folder: a job stores only the
    file name, and run-sim-jobs renders the job's manifests from its own
    --templates later, so a template from any other folder would check here
    and fail at run time.

    Raises:
        TemplateError: the path is not in the templates folder in use.
        typer.BadParameter: no such file, or no such templates folder.
    """
    folder = resolve_templates(templates)
    path = Path(template)
    if path.parent == Path("."):
        return TemplateRenderer(folder), path.name
    if path.parent.resolve() != folder.resolve():
        raise TemplateError(
            f"--template {template} is not in the templates folder {folder} (jobs store only "
            f"the file name and run-sim-jobs renders from its templates folder): put "
            f"{path.name} in the templates folder or pass --templates {path.parent}"
        )
    if not path.is_file():
        raise typer.BadParameter(f"no such file: {template}", param_hint="--template")
    return TemplateRenderer(folder), path.name


def _print_parameters(created: list[Job]) -> None:
    for job in created:
        round_note = f"iteration {job.iteration}, " if job.iteration else ""
        typer.echo(f"# {job.name} ({round_note}seed {job.seed})")
        typer.echo(job.params.parameter_doc_yaml, nl=False)
        if not job.params.parameter_doc_yaml.endswith("\n"):
            typer.echo("")


def _duration(minutes: float) -> str:
    hours, rest = divmod(round(minutes), 60)
    return f"{hours} h {rest} min" if hours else f"{minutes:g} min"
