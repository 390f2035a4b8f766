"""The `sim-ctrl` command line: every command of the platform under one name.

`play` plays one game in process; `refbox`, `agent`, `run-game` and `watch`
run a game over TCP; `create-sim-job`, `create-tournament`, `update-jobs`,
`run-sim-jobs`, `print-results`, `print-job-info`, `cancel-jobs` and
`requeue-jobs` run
tournaments (each is also its own console script); `plot-results`,
`get-delivery-times`, `get-logs` and `view` (the game viewer) look at them.
"""

from __future__ import annotations

import json
import logging
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any

import typer

from sim_ctrl.agents import AGENTS, make_agent
from sim_ctrl.cli.agent import agent as agent_command
from sim_ctrl.cli.app import documented, new_app, say, show_version
from sim_ctrl.cli.cleanup import cleanup as cleanup_command
from sim_ctrl.cli.create import create_sim_job, create_tournament, update_jobs
from sim_ctrl.cli.options import (
    FormatOption,
    OutputFormat,
    RulesOption,
    check_output_file,
    parse_rules,
    write_report_file,
)
from sim_ctrl.cli.plots import get_delivery_times, get_logs, plot_results
from sim_ctrl.cli.refbox import refbox as refbox_command
from sim_ctrl.cli.results import cancel_jobs, print_job_info, print_results, requeue_jobs
from sim_ctrl.cli.run import run_sim_jobs
from sim_ctrl.cli.rungame import run_game as run_game_command
from sim_ctrl.cli.view import view as view_command
from sim_ctrl.cli.watch import watch as watch_command
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.sim.report import summary_lines, validate_report

app = new_app(
    name="sim-ctrl",
    help="sim_ctrl: RoboCup Logistics League games and tournaments, simulated.",
    no_args_is_help=True,
    epilog="\b\nEvery command has -h/--help with its exit codes and examples, --version and "
    "--quiet.\nExamples:\n  sim-ctrl play --team-cyan greedy --team-magenta idle\n"
    "  sim-ctrl play --help",
)


@app.callback()
def main(
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log debug output.")] = False,
    version: Annotated[
        bool,
        typer.Option(
            "--version", is_eager=True, callback=show_version, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )


def _agent_option(value: str) -> str:
    if value != "none" and value not in AGENTS:
        known = ", ".join([*sorted(AGENTS), "none"])
        raise typer.BadParameter(f"unknown agent {value!r}; choose one of: {known}")
    return value


AGENT_CHOICES = "|".join([*sorted(AGENTS), "none"])


@documented(
    exit_codes={
        0: "the game was played (and the report written)",
        1: "the report could not be written (it is printed on stdout instead)",
        2: "bad input: an unknown agent, a bad --rule, a --report folder that does not exist",
    },
    examples=[
        "sim-ctrl play --seed 7 --team-cyan greedy --team-magenta idle --report game.json",
        "sim-ctrl play --team-cyan pddl --team-magenta none --rule robot_speed=0.8",
    ],
)
def play(
    seed: Annotated[int, typer.Option(help="Game seed: field, orders and every chance.")] = 1,
    cyan: Annotated[
        str,
        typer.Option(
            "--team-cyan",
            "--cyan",
            metavar=f"[{AGENT_CHOICES}]",
            help="Agent playing CYAN (the team is named after it).",
            callback=_agent_option,
        ),
    ] = "greedy",
    magenta: Annotated[
        str,
        typer.Option(
            "--team-magenta",
            "--magenta",
            metavar=f"[{AGENT_CHOICES}]",
            help="Agent playing MAGENTA; none for a single-team game.",
            callback=_agent_option,
        ),
    ] = "idle",
    robots: Annotated[int, typer.Option(min=0, max=3, help="Robots per team.")] = 3,
    report: Annotated[
        Path | None,
        typer.Option(
            help="Write the JSON game report to this file ('-' for stdout).", show_default=False
        ),
    ] = None,
    rule: RulesOption = None,
    output: FormatOption = OutputFormat.TABLE,
) -> None:
    """Play one game with in-process agents; print the score and a summary."""
    config = parse_rules(rule or []).config
    check_output_file(report)

    def team(agent: str) -> TeamSetup | None:
        if agent == "none":
            return None
        return TeamSetup(name=agent, agent=make_agent(agent), robots=robots, agent_name=agent)

    started = datetime.now(UTC)
    game = Game(seed, team(cyan), team(magenta), config)
    result = game.play()
    result["start-time"] = started.isoformat(timespec="seconds")
    result["end-time"] = datetime.now(UTC).isoformat(timespec="seconds")
    validate_report(result)
    if report is not None and str(report) == "-":
        json.dump(result, sys.stdout)
        sys.stdout.write("\n")
        return
    written = report is not None and write_report_file(
        report, json.dumps(result, indent=1) + "\n", "play"
    )
    if output is OutputFormat.JSON:
        typer.echo(json.dumps(game_summary(result, report if written else None), indent=1))
    else:
        for line in summary_lines(result):
            say(line)
        if written:
            say(f"report written to {report}")
    if report is not None and not written:
        json.dump(result, sys.stdout)  # the game is not lost: print the report
        sys.stdout.write("\n")
        raise typer.Exit(1)


def game_summary(report: dict[str, Any], path: Path | None) -> dict[str, Any]:
    """What `play --format json` prints: the result of the game, not its event log."""
    keys = ("seed", "teams", "winner", "overtime", "total-points", "game-points", "game-time-end")
    summary: dict[str, Any] = {key: report[key] for key in keys}
    summary["agents"] = {
        colour: {"agent": agent["agent"], "status": agent["status"]}
        for colour, agent in report["agents"].items()
    }
    summary["deliveries"] = len(report["deliveries"])
    summary["report"] = str(path) if path is not None else None
    return summary


app.command("play")(play)
app.command("refbox")(refbox_command)
app.command("agent")(agent_command)
app.command("run-game")(run_game_command)
app.command("watch")(watch_command)
app.command("create-sim-job")(create_sim_job)
app.command("create-tournament")(create_tournament)
app.command("update-jobs")(update_jobs)
app.command("run-sim-jobs")(run_sim_jobs)
app.command("print-results")(print_results)
app.command("print-job-info")(print_job_info)
app.command("cancel-jobs")(cancel_jobs)
app.command("requeue-jobs")(requeue_jobs)
app.command("plot-results")(plot_results)
app.command("get-delivery-times")(get_delivery_times)
app.command("get-logs")(get_logs)
app.command("view")(view_command)
app.command("cleanup")(cleanup_command)


if __name__ == "__main__":  # pragma: no cover
    app()
