"""`rcll-agent` (also `sim-ctrl agent`): run a reference agent as its own process.

Connects to a refbox (`--host`/`--port`, or `RCLL_REFBOX_HOST`/`_PORT`),
says hello with the team's name, colour and crypto key, and plays until the
game is over. Exit codes: 0 game played, 1 refbox unreachable, 3 hello
refused (wrong team, colour or key).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from sim_ctrl.agents import AGENTS, make_agent
from sim_ctrl.cli.base import (
    console_script,
    documented,
    echo,
    say,
    typer,
    waiting_notice,
)
from sim_ctrl.lifeline import watch_runner
from sim_ctrl.protocol.client import ProtocolError, run_agent
from sim_ctrl.refbox.settings import DEFAULT_KEY, DEFAULT_PORT

EXIT_UNREACHABLE = 1
EXIT_REFUSED = 3


ROBOTS = [f"{c}-R{n}" for c in "CM" for n in (1, 2, 3)]


@documented(
    exit_codes={
        0: "the game was played",
        1: "the refbox could not be reached within --connect-timeout",
        2: "bad input: an unknown agent, colour, role or robot",
        3: "the refbox refused the hello (wrong team name, colour or key)",
    },
    examples=[
        "rcll-agent greedy --team-cyan Alpha --key ka --port 4444",
        "rcll-agent pddl --team Beta --color MAGENTA --key kb",
        "rcll-agent greedy --team-cyan Alpha --role robot --robot C-R2",
    ],
    notes="The team is --team-cyan NAME or --team-magenta NAME, or --team NAME with "
    "--color CYAN|MAGENTA (the spelling of the team fragments' pods).",
)
def agent(
    name: Annotated[
        str,
        typer.Argument(
            metavar="AGENT",
            help=f"The reference agent to play: [{'|'.join(sorted(AGENTS))}].",
            autocompletion=lambda: sorted(AGENTS),
            show_default=False,
        ),
    ],
    team_cyan: Annotated[
        str | None,
        typer.Option("--team-cyan", help="Play CYAN as this team.", show_default=False),
    ] = None,
    team_magenta: Annotated[
        str | None,
        typer.Option("--team-magenta", help="Play MAGENTA as this team.", show_default=False),
    ] = None,
    team: Annotated[
        str | None,
        typer.Option(help="Team name, as the refbox knows it (with --color).", show_default=False),
    ] = None,
    color: Annotated[
        str | None,
        typer.Option(
            metavar="[CYAN|MAGENTA]",
            help="The team's colour (with --team).",
            autocompletion=lambda: ["CYAN", "MAGENTA"],
            show_default=False,
        ),
    ] = None,
    key: Annotated[str, typer.Option(help="The team's crypto key.")] = DEFAULT_KEY,
    key_file: Annotated[
        Path | None,
        typer.Option(
            envvar="RCLL_CRYPTO_KEY_FILE",
            help="Read the crypto key from this file (keeps it off the command line).",
            show_default=False,
        ),
    ] = None,
    host: Annotated[str, typer.Option(envvar="RCLL_REFBOX_HOST", help="Refbox host.")] = (
        "127.0.0.1"
    ),
    port: Annotated[int, typer.Option(envvar="RCLL_REFBOX_PORT", help="Refbox port.")] = (
        DEFAULT_PORT
    ),
    role: Annotated[
        str,
        typer.Option(
            metavar="[central|robot]",
            help="central: drive all the team's robots; robot: one (--robot).",
            autocompletion=lambda: ["central", "robot"],
        ),
    ] = "central",
    robot: Annotated[
        str,
        typer.Option(
            metavar=f"[{'|'.join(ROBOTS)}]",
            help="With --role robot: the robot to drive.",
            autocompletion=lambda: ROBOTS,
            show_default=False,
        ),
    ] = "",
    connect_timeout: Annotated[
        float, typer.Option(help="Wall seconds to keep trying to reach the refbox.")
    ] = 30.0,
) -> None:
    """Play one game with a reference agent against a refbox over TCP."""
    watch_runner()  # exit when the local backend's runner dies (sim_ctrl.lifeline)
    team, color = _team_and_color(team_cyan, team_magenta, team, color)
    if key_file is not None:
        try:
            key = key_file.read_text(encoding="utf-8").strip()
        except OSError as error:
            raise typer.BadParameter(
                f"cannot read {key_file}: {error.strerror or error}", param_hint="--key-file"
            ) from error
    if name not in AGENTS:
        raise typer.BadParameter(
            f"unknown agent {name!r}; choose one of: {', '.join(sorted(AGENTS))}",
            param_hint="AGENT",
        )
    if role not in ("central", "robot"):
        raise typer.BadParameter(f"{role!r} is not central or robot", param_hint="--role")
    if role == "robot" and robot not in ROBOTS:
        raise typer.BadParameter(
            f"--role robot needs --robot, one of {', '.join(ROBOTS)}", param_hint="--robot"
        )
    try:
        summary = run_agent(
            make_agent(name),
            host,
            port,
            team=team,
            color=color,
            key=key,
            role=role,
            robot=robot,
            connect_timeout=connect_timeout,
            on_wait=waiting_notice("rcll-agent", host, port, connect_timeout),
        )
    except ProtocolError as error:
        echo(f"rcll-agent: the refbox refused us: {error.message}", err=True)
        raise typer.Exit(EXIT_REFUSED) from error
    except OSError as error:
        echo(f"rcll-agent: cannot reach the refbox at {host}:{port}: {error}", err=True)
        raise typer.Exit(EXIT_UNREACHABLE) from error
    say(
        f"rcll-agent {name} ({team}, {color}): game over at {summary.last_game_time:.0f} s, "
        f"{summary.steps} steps, {summary.requests} requests, {summary.errors} errors"
    )


def _team_and_color(
    team_cyan: str | None, team_magenta: str | None, team: str | None, color: str | None
) -> tuple[str, str]:
    """The team name and colour from --team-cyan / --team-magenta or --team --color."""
    given = [(n, c) for n, c in ((team_cyan, "CYAN"), (team_magenta, "MAGENTA")) if n is not None]
    if len(given) > 1 or (given and (team is not None or color is not None)):
        raise typer.BadParameter(
            "name the team once: --team-cyan NAME, --team-magenta NAME or --team NAME --color C",
            param_hint="--team-cyan",
        )
    if given:
        return given[0]
    if team is None or color is None:
        raise typer.BadParameter(
            "name the team: --team-cyan NAME, --team-magenta NAME or --team NAME --color C",
            param_hint="--team-cyan",
        )
    if color.upper() not in ("CYAN", "MAGENTA"):
        raise typer.BadParameter(f"{color!r} is not CYAN or MAGENTA", param_hint="--color")
    return team, color.upper()


main, __getattr__, __dir__ = console_script(__name__, agent, "rcll-agent", "agent_app")
