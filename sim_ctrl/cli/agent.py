"""`rcll-agent` (also `sim-ctrl agent`): run a reference agent as its own process.

Connects to a refbox (`--host`/`--port`, or `RCLL_REFBOX_HOST`/`_PORT`),
says hello with the team's name, colour and crypto key, and plays until the
game is over. Exit codes: 0 game played, 1 refbox unreachable, 3 hello
refused (wrong team, colour or key).
"""

from __future__ import annotations

import logging
from typing import Annotated

import typer

from sim_ctrl.agents import AGENTS, make_agent
from sim_ctrl.cli.options import waiting_notice
from sim_ctrl.lifeline import watch_runner
from sim_ctrl.protocol.client import ProtocolError, run_agent
from sim_ctrl.refbox.settings import DEFAULT_KEY, DEFAULT_PORT

EXIT_UNREACHABLE = 1
EXIT_REFUSED = 3


def agent(
    name: Annotated[str, typer.Argument(help=f"Reference agent: {', '.join(sorted(AGENTS))}.")],
    team: Annotated[str, typer.Option(help="Team name, as the refbox knows it.")],
    color: Annotated[str, typer.Option(help="CYAN or MAGENTA.")],
    key: Annotated[str, typer.Option(help="The team's crypto key.")] = DEFAULT_KEY,
    host: Annotated[str, typer.Option(envvar="RCLL_REFBOX_HOST", help="Refbox host.")] = (
        "127.0.0.1"
    ),
    port: Annotated[int, typer.Option(envvar="RCLL_REFBOX_PORT", help="Refbox port.")] = (
        DEFAULT_PORT
    ),
    role: Annotated[str, typer.Option(help="central (all robots) or robot (one).")] = "central",
    robot: Annotated[str, typer.Option(help="With --role robot: C-R1 ... M-R3.")] = "",
    connect_timeout: Annotated[
        float, typer.Option(help="Wall seconds to keep trying to reach the refbox.")
    ] = 30.0,
) -> None:
    """Play one game with a reference agent against a refbox over TCP."""
    watch_runner()  # exit when the local backend's runner dies (sim_ctrl.lifeline)
    color = color.upper()
    if color not in ("CYAN", "MAGENTA"):
        raise typer.BadParameter("must be CYAN or MAGENTA", param_hint="--color")
    if name not in AGENTS:
        raise typer.BadParameter(
            f"unknown agent {name!r}; choose one of: {', '.join(sorted(AGENTS))}",
            param_hint="NAME",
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
        typer.echo(f"rcll-agent: the refbox refused us: {error.message}", err=True)
        raise typer.Exit(EXIT_REFUSED) from error
    except OSError as error:
        typer.echo(f"rcll-agent: cannot reach the refbox at {host}:{port}: {error}", err=True)
        raise typer.Exit(EXIT_UNREACHABLE) from error
    typer.echo(
        f"rcll-agent {name} ({team}, {color}): game over at {summary.last_game_time:.0f} s, "
        f"{summary.steps} steps, {summary.requests} requests, {summary.errors} errors"
    )


def main() -> None:
    """Console script `rcll-agent`."""
    logging.basicConfig(level=logging.WARNING, format="rcll-agent %(levelname)s: %(message)s")
    typer.run(agent)
