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
import logging
import os
import sys
from pathlib import Path
from typing import Annotated, Any

from sim_ctrl.cli.base import (
    RULE_OPTION,
    check_output_file,
    console_script,
    documented,
    echo,
    parse_rules,
    typer,
    write_report_file,
    yaml_error_line,
)
from sim_ctrl.lifeline import watch_runner
from sim_ctrl.protocol.wire import dumps
from sim_ctrl.refbox.server import RefboxServer
from sim_ctrl.refbox.settings import ENV_PREFIX, RefboxSettings

log = logging.getLogger(__name__)


def _default(name: str) -> str:
    value = _DEFAULTS[name]
    return repr(value) if value == "" else str(value)


_DEFAULTS = {f.name: f.default for f in dataclasses.fields(RefboxSettings)}


def _opt(name: str, help_text: str, **kwargs: Any) -> Any:
    """An option whose default (RefboxSettings) and env var show in the help;
    the value stays None unless given, so the environment and --config apply."""
    env = f"{ENV_PREFIX}{name.upper()}"
    return typer.Option(
        f"--{name.replace('_', '-')}",
        help=f"{help_text}  [env var: {env}]  [default: {_default(name)}]",
        show_default=False,
        **kwargs,
    )


@documented(
    exit_codes={
        0: "the game was played; its report is the last line of stdout (and in --report)",
        1: "cannot listen on --host/--port, or the report file could not be written",
        2: "bad settings (a flag, an RCLL_REFBOX_* variable or the --config file)",
    },
    examples=[
        "rcll-refbox --team-cyan Alpha --key-cyan ka --team-magenta Beta --key-magenta kb "
        "--seed 7 --report game.json",
        "rcll-refbox --team-cyan Demo --time-mode realtime --time-scale 10 --start manual",
    ],
    notes="Settings: flags win over RCLL_REFBOX_<SETTING> environment variables, which win "
    "over the YAML --config file (keys as the option names, rules: for --rule settings).",
)
def refbox(
    team_cyan: Annotated[
        str | None, _opt("team_cyan", "Cyan team name (empty: no cyan team).")
    ] = None,
    key_cyan: Annotated[str | None, _opt("key_cyan", "Cyan crypto key.")] = None,
    team_magenta: Annotated[
        str | None, _opt("team_magenta", "Magenta team name (empty: a single-team game).")
    ] = None,
    key_magenta: Annotated[str | None, _opt("key_magenta", "Magenta crypto key.")] = None,
    robots_cyan: Annotated[int | None, _opt("robots_cyan", "Cyan robots (0-3).")] = None,
    robots_magenta: Annotated[int | None, _opt("robots_magenta", "Magenta robots (0-3).")] = None,
    seed: Annotated[int | None, _opt("seed", "Game seed: field, orders and every chance.")] = None,
    time_mode: Annotated[
        str | None,
        _opt(
            "time_mode",
            "lockstep: the clock waits for every agent; realtime: game time = scale x wall time.",
            metavar="[lockstep|realtime]",
            autocompletion=lambda: ["lockstep", "realtime"],
        ),
    ] = None,
    time_scale: Annotated[
        float | None, _opt("time_scale", "Realtime: game seconds per wall second.")
    ] = None,
    host: Annotated[str | None, _opt("host", "Address to listen on.")] = None,
    port: Annotated[int | None, _opt("port", "Port to listen on, 0 for any free one.")] = None,
    report: Annotated[
        Path | None, _opt("report", "Also write the JSON game report to this file.")
    ] = None,
    start: Annotated[
        str | None,
        _opt(
            "start",
            "auto: when every team's agent is connected; manual: at a controller's start_game.",
            metavar="[auto|manual]",
            autocompletion=lambda: ["auto", "manual"],
        ),
    ] = None,
    start_timeout: Annotated[
        float | None, _opt("start_timeout", "Wall seconds to wait for the agents before starting.")
    ] = None,
    step_timeout: Annotated[
        float | None, _opt("step_timeout", "Lockstep: wall seconds an agent may take per step.")
    ] = None,
    max_skipped_steps: Annotated[
        int | None,
        _opt(
            "max_skipped_steps",
            "Lockstep: steps in a row an agent may skip before the game stops "
            "waiting for it (until it sends again) and its team is TIMEOUT.",
        ),
    ] = None,
    wait_budget: Annotated[
        float | None,
        typer.Option(
            help="Lockstep: wall seconds one team may keep the game waiting in total "
            "(a chess clock); then steps no longer wait for it. inf: no limit."
        ),
    ] = None,
    max_line_bytes: Annotated[
        int | None, _opt("max_line_bytes", "Longest request line accepted, bytes.")
    ] = None,
    rate_limit: Annotated[
        float | None,
        _opt("rate_limit", "Requests per wall second a client may send on average."),
    ] = None,
    rate_burst: Annotated[
        float | None,
        _opt("rate_burst", "Requests a client may send at once (token bucket size)."),
    ] = None,
    team_rate_limit: Annotated[
        float | None,
        _opt("team_rate_limit", "Requests per wall second all of one team's connections may send."),
    ] = None,
    team_rate_burst: Annotated[
        float | None,
        _opt("team_rate_burst", "Requests one team may send at once (its bucket size)."),
    ] = None,
    control_key: Annotated[
        str | None,
        _opt(
            "control_key",
            "Key a controller must give in hello (empty: a random key is drawn and "
            "printed on stderr, or written to --control-key-file).",
        ),
    ] = None,
    control_key_file: Annotated[
        Path | None,
        _opt("control_key_file", "Write the drawn controller key to this file (mode 0600)."),
    ] = None,
    hello_timeout: Annotated[
        float | None,
        _opt(
            "hello_timeout", "Wall seconds a new connection has to say hello before it is closed."
        ),
    ] = None,
    max_pending_connections: Annotated[
        int | None,
        _opt(
            "max_pending_connections",
            "Connections that may wait for hello; a new one closes the oldest.",
        ),
    ] = None,
    max_team_connections: Annotated[
        int | None,
        _opt(
            "max_team_connections",
            "Open connections one team may have after hello; a hello beyond it is refused.",
        ),
    ] = None,
    max_team_events: Annotated[
        int | None,
        _opt(
            "max_team_events",
            "Skill, drive and prepare events one team may add to the report; "
            "further ones are only counted.",
        ),
    ] = None,
    failed_hellos_per_minute: Annotated[
        float | None,
        _opt(
            "failed_hellos_per_minute",
            "Failed hellos per minute from one address before its hellos are delayed.",
        ),
    ] = None,
    hello_throttle_delay: Annotated[
        float | None,
        _opt("hello_throttle_delay", "Wall seconds a hello from a throttled address waits."),
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option(help="YAML file with settings (flags and env vars win).", show_default=False),
    ] = None,
    rule: Annotated[list[str] | None, typer.Option("--rule", **RULE_OPTION)] = None,
) -> None:
    """Run one game as a referee box that agents drive over TCP."""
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
        "wait_budget": wait_budget,
        "max_line_bytes": max_line_bytes,
        "rate_limit": rate_limit,
        "rate_burst": rate_burst,
        "team_rate_limit": team_rate_limit,
        "team_rate_burst": team_rate_burst,
        "control_key": control_key,
        "control_key_file": str(control_key_file) if control_key_file else None,
        "hello_timeout": hello_timeout,
        "max_pending_connections": max_pending_connections,
        "max_team_connections": max_team_connections,
        "max_team_events": max_team_events,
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
        echo(f"rcll-refbox: {error}", err=True)
        raise typer.Exit(2) from error
    except Exception as error:
        # yaml is imported only to read a --config file: without it, no YAMLError.
        yaml = sys.modules.get("yaml")
        if yaml is None or not isinstance(error, yaml.YAMLError):
            raise
        echo(f"rcll-refbox: {yaml_error_line(config, error)}", err=True)
        raise typer.Exit(2) from error
    if server.control_key_drawn:
        _tell_control_key(server.control_key, settings.control_key_file)
    try:
        result = asyncio.run(server.run())
    except OSError as error:
        echo(f"rcll-refbox: cannot listen on {settings.host}:{settings.port}: {error}", err=True)
        raise typer.Exit(1) from error
    line = dumps(result)  # orjson: the 190 KB report in 0.5 ms, not 3-10
    sys.stdout.write(line + "\n")  # first: the report is never lost to a failed write
    sys.stdout.flush()
    if settings.report and not write_report_file(Path(settings.report), line + "\n", "rcll-refbox"):
        raise typer.Exit(1)


def _tell_control_key(key: str, path: str) -> None:
    """Hand the drawn controller key to whoever runs the controller: a file only
    its owner reads, or stderr."""
    if not path:
        echo(f"rcll-refbox: controller key (give it to run-game --key): {key}", err=True)
        return
    try:
        descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(descriptor, "w", encoding="utf-8") as file:
            file.write(key + "\n")
        os.chmod(path, 0o600)  # an existing file keeps its mode otherwise
    except OSError as error:
        echo(f"rcll-refbox: cannot write the controller key to {path}: {error}", err=True)
        raise typer.Exit(2) from error
    echo(f"rcll-refbox: controller key written to {path}", err=True)


main, __getattr__, __dir__ = console_script(
    __name__, refbox, "rcll-refbox", "refbox_app", logging.INFO
)
