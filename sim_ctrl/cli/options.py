"""Option parsing shared by the commands."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass, fields
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

from sim_ctrl.config import ENV_BACKEND, ENV_DB, ENV_TEMPLATES
from sim_ctrl.sim.config import RulesConfig


@dataclass
class ParsedRules:
    config: RulesConfig
    overrides: dict[str, Any]


def parse_rules(settings: list[str]) -> ParsedRules:
    """Turn repeated `--rule KEY=VALUE` options into a checked RulesConfig.

    Values are read as JSON where they parse (numbers, lists, true/false),
    else as strings.

    Raises:
        typer.BadParameter: not KEY=VALUE, an unknown key or a bad value.
    """
    overrides: dict[str, Any] = {}
    for setting in settings:
        key, sep, raw = setting.partition("=")
        if not sep:
            raise typer.BadParameter(f"{setting!r} is not KEY=VALUE", param_hint="--rule")
        try:
            overrides[key.strip()] = json.loads(raw)
        except json.JSONDecodeError:
            overrides[key.strip()] = raw
    names = [f.name for f in fields(RulesConfig) if f.name != "extra"]
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise typer.BadParameter(
            f"unknown rules setting(s) {', '.join(unknown)}; valid: {', '.join(sorted(names))}",
            param_hint="--rule",
        )
    try:
        return ParsedRules(RulesConfig.from_dict(overrides), overrides)
    except (TypeError, ValueError) as error:
        raise typer.BadParameter(str(error), param_hint="--rule") from error


# ---- options shared by the tournament commands (STYLE rule 7) --------------
# typer adds "[env var: X]" to the help of every option that has an envvar.
def db_option_help() -> str:
    return (
        "Job store: sqlite:///path, a file path, or mongodb://host/db "
        "(default: jobs.sqlite in the user data folder)."
    )


class OutputFormat(StrEnum):
    TABLE = "table"
    JSON = "json"


FormatOption = Annotated[
    OutputFormat,
    typer.Option(
        "--format", help="table (plain text) or json (one JSON document).", case_sensitive=False
    ),
]
RulesOption = Annotated[
    list[str] | None,
    typer.Option(
        "--rule",
        metavar="KEY=VALUE",
        help="Change a rules setting (repeatable), e.g. --rule prepare_loss_probability=0; "
        "docs/rules.md lists them.",
        show_default=False,
    ),
]


DbOption = Annotated[
    str | None,
    typer.Option("--db", envvar=ENV_DB, help=db_option_help(), show_default=False),
]
TemplatesOption = Annotated[
    Path | None,
    typer.Option(
        "--templates",
        envvar=ENV_TEMPLATES,
        help="Folder with game.yaml.j2 and team-*.j2 (default: the shipped templates).",
        show_default=False,
    ),
]
BackendOption = Annotated[
    str,
    typer.Option(
        "--backend",
        envvar=ENV_BACKEND,
        help="local (processes), docker (containers; scripts/build-images first) "
        "or kubernetes.",
    ),
]


def check_output_file(path: Path | None, option: str = "--report") -> None:
    """Refuse, before any work, a file that cannot be written: its folder is
    missing or is not writable, or the path is a folder ('-' means stdout).

    Raises:
        typer.BadParameter: saying which folder is missing or read-only.
    """
    if path is None or str(path) == "-":
        return
    folder = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise typer.BadParameter(f"{path} is a folder, not a file", param_hint=option)
    if not folder.is_dir():
        raise typer.BadParameter(
            f"no folder {folder} to write {path.name} in: create it first", param_hint=option
        )
    if not os.access(folder, os.W_OK):
        raise typer.BadParameter(f"cannot write in the folder {folder}", param_hint=option)


def write_report_file(path: Path, text: str, command: str) -> bool:
    """Write `text` to `path`; on failure say so in one line on stderr and return False."""
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as error:
        typer.echo(f"{command}: cannot write the report to {path}: {error.strerror}", err=True)
        return False
    return True


def yaml_error_line(path: Path | None, error: Exception) -> str:
    """A YAML syntax error as one line: file, line, column and the problem."""
    mark = getattr(error, "problem_mark", None)
    problem = getattr(error, "problem", None) or str(error).splitlines()[0]
    where = f"{path}" if path is not None else "YAML"
    if mark is not None:
        where += f":{mark.line + 1}:{mark.column + 1}"
    return f"{where}: YAML syntax error: {problem}; fix the file"


def waiting_notice(command: str, host: str, port: int, timeout: float) -> Callable[[OSError], None]:
    """What a command that connects to a refbox prints (stderr) while none is there yet."""

    def notice(error: OSError) -> None:
        typer.echo(
            f"{command}: waiting for a refbox at {host}:{port} (up to {timeout:g} s, "
            f"--connect-timeout): {error.strerror or error}",
            err=True,
        )

    return notice


def resolve_db(value: str | None) -> str:
    from sim_ctrl.config import default_db_url

    return value or default_db_url()


def resolve_templates(value: Path | None) -> Path:
    from sim_ctrl.config import default_templates_dir

    path = value or default_templates_dir()
    if not path.is_dir():
        raise typer.BadParameter(f"no such folder: {path}", param_hint="--templates")
    return path
