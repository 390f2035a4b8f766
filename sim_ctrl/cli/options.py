"""Option parsing shared by the commands."""

from __future__ import annotations

import json
from dataclasses import dataclass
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
    try:
        return ParsedRules(RulesConfig.from_dict(overrides), overrides)
    except (TypeError, ValueError) as error:
        raise typer.BadParameter(str(error), param_hint="--rule") from error


# ---- options shared by the tournament commands (STYLE rule 7) --------------
# typer adds "[env var: X]" to the help of every option that has an envvar.
def db_option_help() -> str:
    return "Job store: sqlite:///path, a file path, or mongodb://host/db."


DbOption = Annotated[
    str | None,
    typer.Option("--db", envvar=ENV_DB, help=db_option_help(), show_default=False),
]
TemplatesOption = Annotated[
    Path | None,
    typer.Option(
        "--templates",
        envvar=ENV_TEMPLATES,
        help="Folder with game.yaml.j2 and team-*.j2.",
        show_default=False,
    ),
]
BackendOption = Annotated[
    str,
    typer.Option(
        "--backend",
        envvar=ENV_BACKEND,
        help="local (docker and kubernetes: not available yet).",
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
