"""`plot-results`, `get-delivery-times` and `get-logs`: looking at a tournament's games.

Thin commands (STYLE rule 7) over `sim_ctrl.results.series` / `plots` /
`deliveries` and the store's report summaries (`JobStore.summaries`), with
the store handling and exit codes of `sim_ctrl.cli.results` (0 done, 1 the
store failed, 2 bad input with a one-line message saying what to fix).
Each is its own console script and a `sim-ctrl` subcommand.

- plot-results -t T --plot scores|ratings|head-to-head|points|orders|all -o FILE
  (PNG, SVG or PDF by the name; with `all`, -o is a folder that gets one PNG
  per plot); `--job NAME` or `--report FILE` draws points over time of one game.
- get-delivery-times [-t T | --job NAME | --report FILE] [--format table|csv|json]
  [--plot FILE]
- get-logs NAME [--container POD/CONTAINER] [--try N]: the container logs
  that `run-sim-jobs --retain-logs` kept (the local and Kubernetes backends'
  layout `<logs-basedir>/<namespace>/<pod>/<container>.log`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

from sim_ctrl.cli.app import console_command, documented
from sim_ctrl.cli.options import DbOption, check_output_file
from sim_ctrl.cli.results import _store, _tournament, _usage_error
from sim_ctrl.config import ENV_LOGS, RATING_BOOTSTRAP_SAMPLES, default_logs_dir
from sim_ctrl.results import series
from sim_ctrl.results.standings import Results, collect
from sim_ctrl.store.base import JobStore


class Plot(StrEnum):
    SCORES = "scores"
    RATINGS = "ratings"
    HEAD_TO_HEAD = "head-to-head"
    POINTS = "points"
    ORDERS = "orders"
    ALL = "all"


class DeliveryFormat(StrEnum):
    TABLE = "table"
    CSV = "csv"
    JSON = "json"


TournamentOption = Annotated[
    str | None,
    typer.Option(
        "--tournament",
        "-t",
        help="Tournament (default: the store's only tournament).",
        show_default=False,
    ),
]
JobOption = Annotated[
    str | None,
    typer.Option("--job", "-j", help="One stored game, by job name.", show_default=False),
]
ReportOption = Annotated[
    Path | None,
    typer.Option(
        "--report", "-r", help="One game report file (sim-ctrl play --report).", show_default=False
    ),
]
TeamsArgument = Annotated[
    list[str] | None,
    typer.Argument(metavar="TEAM", help="Only these teams.", show_default=False),
]


def tournament_games(
    store: JobStore, tournament: str, teams: list[str] | None
) -> tuple[Results, dict[str, Mapping[str, Any]]]:
    """The tournament's results and the summaries of its counted games (one read)."""
    summaries = store.summaries(tournament)
    results = collect(store.list_jobs(tournament), summaries, teams)
    results.tournament = tournament
    counted = [row.job for row in results.games if row.counted]
    return results, series.counted_summaries(summaries, counted)


def _one_game(
    command: str, db: str | None, job: str | None, report: Path | None
) -> dict[str, Mapping[str, Any]]:
    """{name: summary} of the one game named by --job or --report."""
    from sim_ctrl.store.summary import summarize

    if report is not None:
        try:
            doc = json.loads(report.read_text(encoding="utf-8"))
        except OSError as error:
            _usage_error(command, f"cannot read {report}: {error.strerror}")
        except ValueError as error:
            _usage_error(command, f"{report} is not a JSON game report: {error}")
        if not isinstance(doc, dict) or "teams" not in doc:
            _usage_error(command, f"{report} is not a game report (no teams field)")
        return {report.name: summarize(doc)}
    assert job is not None
    with _store(db, command) as store:
        record = store.get(job)
        if record is None:
            _usage_error(command, f"no job named {job!r}")
        stored = store.summaries(record.tournament).get(job)
    if stored is None:
        _usage_error(command, f"job {job} has no report (it is {record.status})")
    return {job: stored}


EXIT_CODES = {
    0: "written",
    1: "the store failed",
    2: "bad input: no such tournament, team or job, a bad file name or report",
}


# ---- plot-results ------------------------------------------------------------------
@documented(
    exit_codes=EXIT_CODES,
    examples=[
        "plot-results -t Cup -o plots/",
        "plot-results -t Cup --plot ratings -o ratings.svg",
        "plot-results --job Cup:000003:pddl-vs-greedy --plot points -o game3.png",
        "plot-results --report game.json -o points.pdf",
    ],
)
def plot_results(
    output: Annotated[
        Path,
        typer.Option(
            "--output",
            "-o",
            help="File to write (.png, .svg or .pdf); a folder with --plot all.",
            show_default=False,
        ),
    ],
    plot: Annotated[Plot, typer.Option("--plot", "-p", help="What to draw.")] = Plot.ALL,
    tournament: TournamentOption = None,
    job: JobOption = None,
    report: ReportOption = None,
    bootstrap: Annotated[
        int, typer.Option("--bootstrap", min=0, help="Resamples behind the rating intervals.")
    ] = RATING_BOOTSTRAP_SAMPLES,
    db: DbOption = None,
    team: TeamsArgument = None,
) -> None:
    """Draw a tournament's score distributions, ratings, head-to-head, points over
    game time (averaged, or of one game with --job / --report) and order success."""
    from sim_ctrl.results import plots
    from sim_ctrl.results.ratings import from_rows, rate

    command = "plot-results"
    if job is not None and report is not None:
        _usage_error(command, "give --job or --report, not both")
    one_game = job is not None or report is not None
    if one_game and plot not in (Plot.POINTS, Plot.ALL):
        _usage_error(command, f"--plot {plot} needs a tournament; one game draws --plot points")
    if plot is Plot.ALL and not one_game:
        if output.suffix.lower() in (".png", ".svg", ".pdf"):
            _usage_error(command, f"--plot all writes several files: make -o {output} a folder")
        output.mkdir(parents=True, exist_ok=True)
    else:
        if plot is Plot.ALL:
            plot = Plot.POINTS
        _check_figure_name(command, output)
    figures: dict[str, Any] = {}
    if one_game:
        [(name, summary)] = _one_game(command, db, job, report).items()
        figures["points"] = plots.points_over_time(
            series.game_curves(summary),
            end=float(summary.get("game-time-end") or 900.0),
            entries=series.game_entries(summary),
            title=f"points over game time: {name}",
        )
    else:
        with _store(db, command) as store:
            name = _tournament(store, tournament, command, db)
            try:
                results, games = tournament_games(store, name, team or None)
            except ValueError as error:
                _usage_error(command, str(error))
        wanted = [Plot(p) for p in Plot if p is not Plot.ALL] if plot is Plot.ALL else [plot]
        teams = team or None
        if Plot.RATINGS in wanted or Plot.HEAD_TO_HEAD in wanted:
            rated = rate(from_rows(results.games), teams, samples=bootstrap)
        if Plot.SCORES in wanted:
            figures["scores"] = plots.score_distributions(
                series.team_points(games, teams), title=f"{name}: points per game"
            )
        if Plot.RATINGS in wanted:
            figures["ratings"] = plots.ratings(
                [r.to_dict() for r in rated.ratings], title=f"{name}: ratings"
            )
        if Plot.HEAD_TO_HEAD in wanted:
            order = [r.team for r in rated.ratings] or sorted({h.team for h in rated.head_to_head})
            figures["head-to-head"] = plots.head_to_head(
                order, [h.to_dict() for h in rated.head_to_head], title=f"{name}: head to head"
            )
        if Plot.POINTS in wanted:
            figures["points"] = plots.points_over_time(
                series.mean_curves(games, teams), title=f"{name}: mean points over game time"
            )
        if Plot.ORDERS in wanted:
            figures["orders"] = plots.order_success(
                series.order_rates(games, teams), title=f"{name}: orders served in their window"
            )
    for key, figure in figures.items():
        path = output / f"{key}.png" if output.is_dir() else output
        plots.save(figure, path)
        typer.echo(f"wrote {path}")


def _check_figure_name(command: str, path: Path) -> None:
    if path.suffix.lower() not in (".png", ".svg", ".pdf"):
        _usage_error(command, f"cannot tell the format of {path}: name it .png, .svg or .pdf")
    try:
        check_output_file(path, "--output")
    except typer.BadParameter as error:
        _usage_error(command, error.message)


# ---- get-delivery-times ----------------------------------------------------------------
@documented(
    exit_codes=EXIT_CODES,
    examples=[
        "get-delivery-times -t Cup",
        "get-delivery-times -t Cup --format csv > deliveries.csv",
        "get-delivery-times --report game.json --plot deliveries.png",
    ],
)
def get_delivery_times(
    tournament: TournamentOption = None,
    job: JobOption = None,
    report: ReportOption = None,
    output: Annotated[
        DeliveryFormat, typer.Option("--format", help="table, csv or json.", case_sensitive=False)
    ] = DeliveryFormat.TABLE,
    plot: Annotated[
        Path | None,
        typer.Option("--plot", help="Also draw them into this .png/.svg/.pdf.", show_default=False),
    ] = None,
    db: DbOption = None,
    team: TeamsArgument = None,
) -> None:
    """Every delivery: its order, product complexity, delivery window, game time,
    outcome and points, for a tournament's counted games or one game."""
    from sim_ctrl.results.deliveries import as_csv, as_table, delivery_rows

    command = "get-delivery-times"
    if job is not None and report is not None:
        _usage_error(command, "give --job or --report, not both")
    if plot is not None:
        _check_figure_name(command, plot)
    if job is not None or report is not None:
        games = _one_game(command, db, job, report)
    else:
        with _store(db, command) as store:
            name = _tournament(store, tournament, command, db)
            try:
                _, games = tournament_games(store, name, team or None)
            except ValueError as error:
                _usage_error(command, str(error))
    rows = delivery_rows(games, team or None)
    if output is DeliveryFormat.JSON:
        typer.echo(json.dumps([row.to_dict() for row in rows], indent=1))
    elif output is DeliveryFormat.CSV:
        typer.echo(as_csv(rows), nl=False)
    else:
        for line in as_table(rows):
            typer.echo(line)
    if plot is not None:
        from sim_ctrl.results import plots

        plots.save(plots.delivery_times([row.to_dict() for row in rows]), plot)
        typer.echo(f"wrote {plot}", err=output is not DeliveryFormat.TABLE)


# ---- get-logs ----------------------------------------------------------------------
@documented(
    exit_codes={0: "printed", 1: "the store failed", 2: "no such job, try, container or logs"},
    examples=[
        "get-logs Cup:000001:greedy-vs-pddl",
        "get-logs Cup:000001:greedy-vs-pddl --list",
        "get-logs Cup:000001:greedy-vs-pddl -c sim-refbox/refbox --try 2",
    ],
)
def get_logs(
    name: Annotated[str, typer.Argument(metavar="NAME", help="Job name, e.g. T:000007:A-vs-B.")],
    container: Annotated[
        str | None,
        typer.Option(
            "--container",
            "-c",
            help="Only this container, as POD/CONTAINER or CONTAINER (default: all).",
            show_default=False,
        ),
    ] = None,
    attempt: Annotated[
        int | None,
        typer.Option("--try", min=1, help="Which try (default: the last).", show_default=False),
    ] = None,
    logs_basedir: Annotated[
        Path | None,
        typer.Option(
            envvar=ENV_LOGS,
            help="Where run-sim-jobs --retain-logs kept them (default: the user data folder).",
            show_default=False,
        ),
    ] = None,
    list_only: Annotated[
        bool, typer.Option("--list", help="Only list the containers with logs.")
    ] = False,
    db: DbOption = None,
) -> None:
    """Print the container logs of a job's game, kept by run-sim-jobs --retain-logs."""
    from sim_ctrl.runner.job import game_namespace

    command = "get-logs"
    with _store(db, command) as store:
        job = store.get(name)
        if job is None:
            _usage_error(command, f"no job named {name!r}")
    tries = attempt or job.tries
    if tries < 1:
        _usage_error(command, f"{name} has not been tried yet (it is {job.status})")
    base = logs_basedir or default_logs_dir()
    namespace = game_namespace(name, tries)
    folders = sorted(base.glob(f"{namespace}*"))
    folders = [f for f in folders if f.name == namespace or f.name.startswith(namespace + ".")]
    if not folders:
        _usage_error(
            command,
            f"no logs of {name} try {tries} in {base} (folder {namespace}): run it with "
            "run-sim-jobs --retain-logs, or point --logs-basedir at the folder used",
        )
    files = sorted(p for p in folders[-1].rglob("*.log") if p.is_file())
    known = [f"{p.parent.name}/{p.stem}" for p in files]
    if container is not None:
        picked = [p for p, k in zip(files, known, strict=True) if container in (k, k.split("/")[1])]
        if not picked:
            _usage_error(
                command, f"no container {container!r}; containers: {', '.join(known) or 'none'}"
            )
        files = picked
    if list_only:
        for path, key in zip(files, known, strict=False):
            typer.echo(f"{key}  {path.stat().st_size} bytes  {path}")
        return
    for path in files:
        if container is None:
            typer.echo(f"==> {path.parent.name}/{path.stem} <==")
        typer.echo(path.read_text(encoding="utf-8", errors="replace"), nl=False)


# ---- console scripts ---------------------------------------------------------------
plot_results_app, plot_results_main = console_command(plot_results, "plot-results")
get_delivery_times_app, get_delivery_times_main = console_command(
    get_delivery_times, "get-delivery-times"
)
get_logs_app, get_logs_main = console_command(get_logs, "get-logs")
