"""Option parsing shared by the commands."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import typer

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
