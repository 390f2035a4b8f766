"""`sim-ctrl view`: a game viewer in the browser, as one self-contained HTML file.

`sim-ctrl view REPORT.json [-o game.html]` and `sim-ctrl view --job NAME`
write the replay page of a report (`sim_ctrl.viewer.replay.replay_html`):
open it in any browser, no network needed. `sim-ctrl view --live --port P`
follows a running refbox instead: it connects as a controller (like `sim-ctrl
watch`; `--refbox-host/--refbox-port/--key`) and serves the live page on
http://127.0.0.1:P/ until the game is over and the replay has been served
(Ctrl-C stops it earlier).
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Annotated, Any

import typer

from sim_ctrl.cli.app import command_app, documented, say
from sim_ctrl.cli.options import DbOption, check_output_file
from sim_ctrl.cli.results import _store, _usage_error
from sim_ctrl.refbox.settings import DEFAULT_PORT

VIEW_PORT = 8765
"""Loopback port of the live viewer page."""
CONNECT_TIMEOUT = 15.0
"""Wall seconds --live keeps trying to reach the refbox."""


@documented(
    exit_codes={
        0: "written (or, with --live, the game ended)",
        1: "the store failed, or the refbox could not be reached",
        2: "bad input: no such report file or job, a report that is not one",
    },
    examples=[
        "sim-ctrl view game.json",
        "sim-ctrl view game.json -o replay.html",
        "sim-ctrl view --job Cup:000003:pddl-vs-greedy",
        "sim-ctrl view --live --port 8765 --refbox-port 4444 --key KEY",
    ],
)
def view(
    report: Annotated[
        Path | None,
        typer.Argument(metavar="REPORT.json", help="A game report file.", show_default=False),
    ] = None,
    output: Annotated[
        Path | None,
        typer.Option(
            "--output",
            "-o",
            help="The HTML file to write (default: the report's name with .html, "
            "or the job's name).",
            show_default=False,
        ),
    ] = None,
    job: Annotated[
        str | None,
        typer.Option("--job", "-j", help="View a stored game, by job name.", show_default=False),
    ] = None,
    live: Annotated[
        bool, typer.Option("--live", help="Follow a running refbox in the browser.")
    ] = False,
    port: Annotated[
        int, typer.Option("--port", min=1, max=65535, help="Port of the live page (loopback).")
    ] = VIEW_PORT,
    refbox_host: Annotated[str, typer.Option("--refbox-host", help="Refbox host.")] = "127.0.0.1",
    refbox_port: Annotated[int, typer.Option("--refbox-port", help="Refbox port.")] = DEFAULT_PORT,
    key: Annotated[str, typer.Option("--key", help="The refbox's controller key.")] = "",
    start: Annotated[
        bool, typer.Option("--start", help="Send start_game (a refbox with --start manual).")
    ] = False,
    db: DbOption = None,
) -> None:
    """Write a game's replay as one HTML file, or follow a running game live."""
    command = "view"
    given = [name for name, value in (("REPORT", report), ("--job", job)) if value is not None]
    if live:
        if given:
            _usage_error(command, f"--live follows a refbox; drop {' and '.join(given)}")
        _live(port, refbox_host, refbox_port, key, start)
        return
    if len(given) != 1:
        _usage_error(command, "give a REPORT.json file or --job NAME (or --live)")
    from sim_ctrl.viewer.replay import replay_html

    if report is not None:
        try:
            doc = json.loads(report.read_text(encoding="utf-8"))
        except OSError as error:
            _usage_error(command, f"cannot read {report}: {error.strerror}")
        except ValueError as error:
            _usage_error(command, f"{report} is not JSON: {error}")
        target = output or report.with_suffix(".html")
        title = report.stem
    else:
        assert job is not None
        with _store(db, command) as store:
            record = store.get(job)
            if record is None:
                _usage_error(command, f"no job named {job!r}")
            doc = store.report(job)
        if doc is None:
            _usage_error(command, f"job {job} has no report (it is {record.status})")
        target = output or Path(job.replace(":", "_") + ".html")
        title = job
    if target.suffix.lower() not in (".html", ".htm"):
        _usage_error(command, f"name the output {target} .html")
    try:
        check_output_file(target, "--output")
    except typer.BadParameter as error:
        _usage_error(command, error.message)
    if not isinstance(doc, dict):
        _usage_error(command, "the report is not a JSON object")
    try:
        page = replay_html(doc, title=title)
    except ValueError as error:
        _usage_error(command, str(error))
    target.write_text(page, encoding="utf-8")
    say(f"wrote {target} ({len(page.encode()) // 1024} KiB): open it in a browser")


def _live(port: int, host: str, refbox_port: int, key: str, start: bool) -> None:
    from sim_ctrl.protocol.client import ProtocolError
    from sim_ctrl.viewer.live import LiveRelay, make_server

    relay = LiveRelay(host, refbox_port, key, start=start)
    try:
        relay.connect(CONNECT_TIMEOUT)
    except (OSError, ConnectionError, ProtocolError) as error:
        typer.echo(f"view: cannot follow the refbox at {host}:{refbox_port}: {error}", err=True)
        raise typer.Exit(1) from error
    try:
        server = make_server(relay, port)
    except OSError as error:
        relay.close()
        _usage_error("view", f"cannot serve on 127.0.0.1:{port}: {error.strerror}")
    threading.Thread(target=relay.run, name="refbox-relay", daemon=True).start()
    threading.Thread(target=server.serve_forever, name="live-viewer", daemon=True).start()
    say(f"live viewer on http://127.0.0.1:{server.server_address[1]}/ (Ctrl-C stops)")
    try:
        relay.done.wait()
        say("game over" if relay.report is not None else f"stopped: {relay.error}")
        # keep serving a while so an open page can fetch the replay
        relay.done.clear()
        relay.done.wait(LINGER_SECONDS)
    except KeyboardInterrupt:
        say("stopped")
    finally:
        server.shutdown()
        server.server_close()
        relay.close()


LINGER_SECONDS = 30.0
"""Wall seconds the live page stays served after the game, for its replay."""

view_app = command_app(view, "view")
"""`sim-ctrl view` as an app of its own (the tests invoke it)."""


def write_tournament_site(
    command: str, db: str | None, folder: Path, results: Any, ratings: Any, replays: int
) -> None:
    """print-results --html: the tournament site (standings, ratings, plots, a replay per game)."""
    from sim_ctrl.results import series
    from sim_ctrl.viewer.tournament import write_site

    if folder.exists() and not folder.is_dir():
        _usage_error(command, f"--html {folder} is a file: give a folder")
    with _store(db, command) as store:
        summaries = store.summaries(results.tournament)
        counted = [row.job for row in results.games if row.counted]
        try:
            index = write_site(
                folder,
                results,
                ratings,
                series.counted_summaries(summaries, counted),
                store.report,
                replays,
            )
        except OSError as error:
            _usage_error(command, f"cannot write the site into {folder}: {error.strerror}")
    say(f"wrote {index}", err=True)
