"""`run-game`: the per-game controller in the sim pod (rc11-sim-ctrl's run-game).

Connects to the refbox as a controller, waits until every team's agent is
connected (or `--start-timeout` passes), starts the game, waits for its end
and prints the game report as the last line of stdout. Exit codes: 0 game
played; 1 the refbox could not be reached, refused the controller key, died
before the game ended, or the game did not end within `--game-timeout`;
2 no agent of any team connected (nothing to play: an infrastructure
failure, so the job is retried).

The controller key (`--key`, or RCLL_REFBOX_CONTROL_KEY as the refbox reads
it) is what keeps a team's agent from starting the game itself: the sim pod
template gives both containers the same random key from a Secret.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Annotated, Any

from sim_ctrl.cli.base import console_script, documented, echo, typer
from sim_ctrl.lifeline import watch_runner
from sim_ctrl.protocol.client import Connection, ProtocolError
from sim_ctrl.refbox.settings import DEFAULT_PORT

EXIT_REFBOX = 1
EXIT_NOBODY = 2
POLL_SECONDS = 0.05


@documented(
    exit_codes={
        0: "the game was played; its report is the last line of stdout",
        1: "the refbox could not be reached, refused the key, died, or the game timed out",
        2: "no agent of any team connected within --start-timeout",
    },
    examples=[
        "run-game --host refbox --port 4444",
        "RCLL_REFBOX_CONTROL_KEY=secret run-game --start-timeout 30",
    ],
)
def run_game(
    host: Annotated[str, typer.Option(envvar="RCLL_REFBOX_HOST", help="Refbox host.")] = (
        "127.0.0.1"
    ),
    port: Annotated[int, typer.Option(envvar="RCLL_REFBOX_PORT", help="Refbox port.")] = (
        DEFAULT_PORT
    ),
    key: Annotated[
        str,
        typer.Option(
            envvar="RCLL_REFBOX_CONTROL_KEY",
            show_envvar=True,
            help="The refbox's controller key, if it has one.",
        ),
    ] = "",
    connect_timeout: Annotated[
        float, typer.Option(help="Wall seconds to keep trying to reach the refbox.")
    ] = 60.0,
    start_timeout: Annotated[
        float, typer.Option(help="Wall seconds to wait for the agents before starting.")
    ] = 60.0,
    game_timeout: Annotated[
        float, typer.Option(help="Wall seconds the game may take once started (exit 1 after).")
    ] = 3600.0,
) -> None:
    """Wait for the agents, start the game, print its report."""
    watch_runner()  # exit when the local backend's runner dies (sim_ctrl.lifeline)

    def fail(code: int, text: str) -> typer.Exit:
        echo(f"run-game: {text}", err=True)
        return typer.Exit(code)

    try:
        connection = Connection(host, port, connect_timeout)
    except OSError as error:
        raise fail(EXIT_REFBOX, f"cannot reach the refbox at {host}:{port}: {error}") from error
    try:
        status: dict[str, Any] = connection.call(
            "hello", {"role": "controller", "key": key, "follow": False}
        )
        deadline = time.monotonic() + start_timeout
        while status["missing"] and time.monotonic() < deadline:
            time.sleep(POLL_SECONDS)
            status = connection.call("status")
        if status["missing"]:
            if not status["connected"]:
                raise fail(EXIT_NOBODY, f"no agent connected within {start_timeout:g} s")
            echo(f"run-game: starting without {', '.join(status['missing'])}", err=True)
        connection.call("start_game")
        deadline = time.monotonic() + game_timeout
        while True:
            try:
                message = connection.receive(timeout=max(0.0, deadline - time.monotonic()))
            except TimeoutError:
                raise fail(EXIT_REFBOX, f"the game did not end within {game_timeout:g} s") from None
            if message is None:
                raise fail(EXIT_REFBOX, "the refbox closed the connection before the game ended")
            if message.get("method") == "game_over":
                sys.stdout.write(json.dumps(message["params"]["report"]) + "\n")
                sys.stdout.flush()
                return
    except (ConnectionError, ProtocolError) as error:
        raise fail(EXIT_REFBOX, f"lost the refbox: {error}") from error
    finally:
        connection.close()


main, __getattr__, __dir__ = console_script(__name__, run_game, "run-game", "run_game_app")
