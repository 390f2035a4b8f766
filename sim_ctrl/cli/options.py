"""Option parsing shared by the commands: typer's annotated options (--format,
--rule, --db, --templates, --backend), and the checks of `sim_ctrl.cli.base`
(which needs no typer, for a game's processes) re-exported."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from sim_ctrl.cli.base import (
    RULE_OPTION,
    ParsedRules,
    check_output_file,
    parse_rules,
    waiting_notice,
    write_report_file,
    yaml_error_line,
)
from sim_ctrl.config import ENV_BACKEND, ENV_DB, ENV_TEMPLATES

__all__ = [
    "RULE_OPTION",
    "BackendOption",
    "DbOption",
    "FormatOption",
    "OutputFormat",
    "ParsedRules",
    "RulesOption",
    "TemplatesOption",
    "check_output_file",
    "parse_rules",
    "resolve_db",
    "resolve_templates",
    "waiting_notice",
    "write_report_file",
    "yaml_error_line",
]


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
RulesOption = Annotated[list[str] | None, typer.Option("--rule", **RULE_OPTION)]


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
        help="local (processes), docker (containers; scripts/build-images first) or kubernetes.",
    ),
]


def resolve_db(value: str | None) -> str:
    from sim_ctrl.config import default_db_url

    return value or default_db_url()


def resolve_templates(value: Path | None) -> Path:
    from sim_ctrl.config import default_templates_dir

    path = value or default_templates_dir()
    if not path.is_dir():
        raise typer.BadParameter(f"no such folder: {path}", param_hint="--templates")
    return path
