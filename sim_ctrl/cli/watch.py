"""`sim-ctrl watch`: follow a running refbox game from the terminal.

Connects as a controller and prints the game clock and score once per game
second, every point entry as it is scored, and the summary at the end. With
`--start` it also starts a refbox that waits for a controller (`--start manual`).
"""

from __future__ import annotations

from typing import Annotated

import typer

from sim_ctrl.cli.app import documented, say
from sim_ctrl.cli.options import waiting_notice
from sim_ctrl.protocol.client import Connection, ProtocolError
from sim_ctrl.refbox.settings import DEFAULT_PORT
from sim_ctrl.sim.report import summary_lines

WATCH_CONNECT_TIMEOUT = 15.0
"""Wall seconds `watch` keeps trying to reach a refbox (one that is still starting)."""


@documented(
    exit_codes={
        0: "the game ended (or the refbox closed the connection)",
        1: "the refbox could not be reached within --connect-timeout, or refused the key",
    },
    examples=[
        "sim-ctrl watch --port 4444 --start",
        "sim-ctrl watch --host 127.0.0.1 --port 4444 --every 60 --connect-timeout 60",
    ],
)
def watch(
    host: Annotated[str, typer.Option(envvar="RCLL_REFBOX_HOST", help="Refbox host.")] = (
        "127.0.0.1"
    ),
    port: Annotated[int, typer.Option(envvar="RCLL_REFBOX_PORT", help="Refbox port.")] = (
        DEFAULT_PORT
    ),
    key: Annotated[str, typer.Option(help="The refbox's controller key, if it has one.")] = "",
    start: Annotated[
        bool, typer.Option(help="Send start_game (for a refbox started with --start manual).")
    ] = False,
    every: Annotated[float, typer.Option(help="Print the clock every N game seconds.")] = 10.0,
    connect_timeout: Annotated[
        float, typer.Option(min=0.0, help="Wall seconds to keep trying to reach the refbox.")
    ] = WATCH_CONNECT_TIMEOUT,
) -> None:
    """Print the clock, the score and every point of a refbox game as it is played."""
    try:
        connection = Connection(
            host, port, connect_timeout, waiting_notice("watch", host, port, connect_timeout)
        )
    except OSError as error:
        typer.echo(f"watch: cannot reach the refbox at {host}:{port}: {error}", err=True)
        raise typer.Exit(1) from error
    try:
        status = connection.call("hello", {"role": "controller", "key": key})
        teams = status["teams"]
        say(
            f"watching {teams.get('CYAN', '-')} (CYAN) vs {teams.get('MAGENTA', '-')} "
            f"(MAGENTA) on {host}:{port}, phase {status['phase']}"
        )
        if start:
            connection.call("start_game")
        last_clock = -every
        while True:
            message = connection.receive()
            if message is None:
                typer.echo("watch: the refbox closed the connection")
                return
            method, params = message.get("method"), message.get("params", {})
            if method == "game_state" and params["game_time"] >= last_clock + every:
                last_clock = params["game_time"]
                say(
                    f"{params['game_time']:7.1f} s  {params['phase']:<10} "
                    f"CYAN {params['points_cyan']:>4} : {params['points_magenta']:<4} MAGENTA"
                )
            elif method == "points":
                typer.echo(
                    f"{params['game-time']:7.1f} s  {params['team']:<7} "
                    f"{params['points']:+4d}  {params['reason']}"
                )
            elif method == "game_over":
                for line in summary_lines(params["report"]):
                    typer.echo(line)
                return
    except (ConnectionError, ProtocolError) as error:
        typer.echo(f"watch: {error}", err=True)
        raise typer.Exit(1) from error
    finally:
        connection.close()
