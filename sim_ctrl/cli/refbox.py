"""`rcll-refbox` (also `sim-ctrl refbox`): run one game as a referee-box process.

Listens on TCP, waits for the agents, plays the game, writes the report to
`--report` and as the last line of stdout, exits 0. Settings come from flags,
`RCLL_REFBOX_*` environment variables and an optional YAML `--config` file.
Without a controller key it draws one and prints it on stderr (or writes it
to `--control-key-file`): a controller (run-game, `sim-ctrl watch`) needs it.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import os
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
import yaml

from sim_ctrl.cli.options import (
    check_output_file,
    parse_rules,
    write_report_file,
    yaml_error_line,
)
from sim_ctrl.lifeline import watch_runner
from sim_ctrl.refbox.server import RefboxServer
from sim_ctrl.refbox.settings import RefboxSettings

log = logging.getLogger(__name__)


def refbox(
    team_cyan: Annotated[str | None, typer.Option(help="Cyan team name.")] = None,
    key_cyan: Annotated[str | None, typer.Option(help="Cyan crypto key.")] = None,
    team_magenta: Annotated[
        str | None, typer.Option(help="Magenta team name (empty: single-team game).")
    ] = None,
    key_magenta: Annotated[str | None, typer.Option(help="Magenta crypto key.")] = None,
    robots_cyan: Annotated[int | None, typer.Option(help="Cyan robots (0-3).")] = None,
    robots_magenta: Annotated[int | None, typer.Option(help="Magenta robots (0-3).")] = None,
    seed: Annotated[int | None, typer.Option(help="Game seed.")] = None,
    time_mode: Annotated[str | None, typer.Option(help="lockstep (default) or realtime.")] = None,
    time_scale: Annotated[
        float | None, typer.Option(help="Realtime: game seconds per wall second.")
    ] = None,
    host: Annotated[
        str | None, typer.Option(help="Address to listen on (env RCLL_REFBOX_HOST).")
    ] = None,
    port: Annotated[
        int | None, typer.Option(help="Port to listen on, 0 for any (env RCLL_REFBOX_PORT).")
    ] = None,
    report: Annotated[Path | None, typer.Option(help="Write the JSON game report here.")] = None,
    start: Annotated[
        str | None, typer.Option(help="auto: when the agents are connected; manual: controller.")
    ] = None,
    start_timeout: Annotated[
        float | None, typer.Option(help="Wall seconds to wait for agents before starting.")
    ] = None,
    step_timeout: Annotated[
        float | None, typer.Option(help="Lockstep: wall seconds an agent may take per step.")
    ] = None,
    max_skipped_steps: Annotated[
        int | None,
        typer.Option(
            help="Lockstep: steps in a row an agent may skip before the game stops "
            "waiting for it (until it sends again) and its team is TIMEOUT."
        ),
    ] = None,
    max_line_bytes: Annotated[
        int | None, typer.Option(help="Longest request line accepted, bytes.")
    ] = None,
    rate_limit: Annotated[
        float | None, typer.Option(help="Requests per wall second a client may send on average.")
    ] = None,
    rate_burst: Annotated[
        float | None, typer.Option(help="Requests a client may send at once (token bucket size).")
    ] = None,
    team_rate_limit: Annotated[
        float | None,
        typer.Option(help="Requests per wall second all of one team's connections may send."),
    ] = None,
    team_rate_burst: Annotated[
        float | None, typer.Option(help="Requests one team may send at once (its bucket size).")
    ] = None,
    control_key: Annotated[
        str | None,
        typer.Option(
            help="Key a controller must give in hello (empty: a random key is drawn and "
            "printed on stderr, or written to --control-key-file)."
        ),
    ] = None,
    control_key_file: Annotated[
        Path | None,
        typer.Option(help="Write the drawn controller key to this file (mode 0600)."),
    ] = None,
    hello_timeout: Annotated[
        float | None,
        typer.Option(help="Wall seconds a new connection has to say hello before it is closed."),
    ] = None,
    max_pending_connections: Annotated[
        int | None,
        typer.Option(help="Connections that may wait for hello; a new one closes the oldest."),
    ] = None,
    failed_hellos_per_minute: Annotated[
        float | None,
        typer.Option(
            help="Failed hellos per minute from one address before its hellos are delayed."
        ),
    ] = None,
    hello_throttle_delay: Annotated[
        float | None,
        typer.Option(help="Wall seconds a hello from a throttled address waits."),
    ] = None,
    config: Annotated[
        Path | None, typer.Option(help="YAML file with settings (flags override it).")
    ] = None,
    rule: Annotated[
        list[str] | None, typer.Option(help="Rules override KEY=VALUE (repeatable).")
    ] = None,
) -> None:
    """Run one game as a referee box that agents drive over TCP.

    Every option can also be set as an environment variable RCLL_REFBOX_<OPTION>
    (e.g. RCLL_REFBOX_STEP_TIMEOUT) or in the --config file; flags win over the
    environment, which wins over the file.
    """
    watch_runner()  # exit when the local backend's runner dies (sim_ctrl.lifeline)
    flags: dict[str, Any] = {
        "team_cyan": team_cyan,
        "key_cyan": key_cyan,
        "team_magenta": team_magenta,
        "key_magenta": key_magenta,
        "robots_cyan": robots_cyan,
        "robots_magenta": robots_magenta,
        "seed": seed,
        "time_mode": time_mode,
        "time_scale": time_scale,
        "host": host,
        "port": port,
        "report": str(report) if report else None,
        "start": start,
        "start_timeout": start_timeout,
        "step_timeout": step_timeout,
        "max_skipped_steps": max_skipped_steps,
        "max_line_bytes": max_line_bytes,
        "rate_limit": rate_limit,
        "rate_burst": rate_burst,
        "team_rate_limit": team_rate_limit,
        "team_rate_burst": team_rate_burst,
        "control_key": control_key,
        "control_key_file": str(control_key_file) if control_key_file else None,
        "hello_timeout": hello_timeout,
        "max_pending_connections": max_pending_connections,
        "failed_hellos_per_minute": failed_hellos_per_minute,
        "hello_throttle_delay": hello_throttle_delay,
    }
    if config is not None and not config.is_file():
        raise typer.BadParameter(f"no such file: {config}", param_hint="--config")
    try:
        settings = RefboxSettings.merged(config_file=config, flags=flags)
        check_output_file(Path(settings.report) if settings.report else None)
        if rule:
            overrides = parse_rules(rule).overrides
            settings = dataclasses.replace(settings, rules={**settings.rules, **overrides})
        server = RefboxServer(settings)
    except ValueError as error:
        typer.echo(f"rcll-refbox: {error}", err=True)
        raise typer.Exit(2) from error
    except yaml.YAMLError as error:
        typer.echo(f"rcll-refbox: {yaml_error_line(config, error)}", err=True)
        raise typer.Exit(2) from error
    if server.control_key_drawn:
        _tell_control_key(server.control_key, settings.control_key_file)
    try:
        result = asyncio.run(server.run())
    except OSError as error:
        typer.echo(
            f"rcll-refbox: cannot listen on {settings.host}:{settings.port}: {error}", err=True
        )
        raise typer.Exit(1) from error
    line = json.dumps(result, separators=(",", ":"))
    sys.stdout.write(line + "\n")  # first: the report is never lost to a failed write
    sys.stdout.flush()
    if settings.report and not write_report_file(Path(settings.report), line + "\n", "rcll-refbox"):
        raise typer.Exit(1)


def _tell_control_key(key: str, path: str) -> None:
    """Hand the drawn controller key to whoever runs the controller: a file only
    its owner reads, or stderr."""
    if not path:
        typer.echo(f"rcll-refbox: controller key (give it to run-game --key): {key}", err=True)
        return
    try:
        descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(descriptor, "w", encoding="utf-8") as file:
            file.write(key + "\n")
        os.chmod(path, 0o600)  # an existing file keeps its mode otherwise
    except OSError as error:
        typer.echo(f"rcll-refbox: cannot write the controller key to {path}: {error}", err=True)
        raise typer.Exit(2) from error
    typer.echo(f"rcll-refbox: controller key written to {path}", err=True)


def main() -> None:
    """Console script `rcll-refbox`."""
    logging.basicConfig(level=logging.INFO, format="rcll-refbox %(levelname)s: %(message)s")
    typer.run(refbox)
