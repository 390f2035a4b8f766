"""The console scripts' fast path parses plain command lines as typer does, else defers.

A game's processes (rcll-refbox, run-game, rcll-agent) start with plain
`--option value` command lines; `sim_ctrl.cli.fastpath` parses those without
typer's pydantic coercion (0.2 CPU s a process). Anything else goes to typer.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import pytest
import typer

from sim_ctrl.cli import agent, fastpath, refbox, rungame


def parse(function: Any, argv: list[str]) -> dict[str, Any] | None:
    params = fastpath._params(function)
    assert params is not None, "the command should have a fast path"
    return fastpath._parse(params, argv)


def test_an_agent_command_line_from_the_templates(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RCLL_REFBOX_HOST", "10.1.2.3")
    monkeypatch.delenv("RCLL_REFBOX_PORT", raising=False)
    argv = ["greedy", "--team", "T", "--color", "CYAN", "--key=k", "--connect-timeout", "5"]
    kwargs = parse(agent.agent, argv)
    assert kwargs is not None
    assert kwargs["name"] == "greedy" and kwargs["team"] == "T" and kwargs["color"] == "CYAN"
    assert kwargs["key"] == "k" and kwargs["connect_timeout"] == 5.0
    assert kwargs["host"] == "10.1.2.3"  # from its env var
    assert kwargs["port"] == 4444 and kwargs["role"] == "central" and kwargs["team_cyan"] is None


def test_a_refbox_command_line(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RCLL_REFBOX_SEED", "99")  # the refbox reads its env vars itself
    argv = ["--team-cyan", "A", "--seed", "7", "--port", "0", "--report", "r.json"]
    kwargs = parse(refbox.refbox, [*argv, "--rule", "a=1", "--rule", "b=2"])
    assert kwargs is not None
    assert kwargs["team_cyan"] == "A" and kwargs["seed"] == 7 and kwargs["port"] == 0
    assert kwargs["report"] == Path("r.json") and kwargs["rule"] == ["a=1", "b=2"]
    assert kwargs["team_magenta"] is None and kwargs["config"] is None
    again = parse(refbox.refbox, argv)
    assert again is not None and again["rule"] is None


def test_run_game_reads_its_key_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RCLL_REFBOX_CONTROL_KEY", "secret")
    kwargs = parse(rungame.run_game, ["--host", "refbox", "--port", "4444"])
    assert kwargs == {
        "host": "refbox",
        "port": 4444,
        "key": "secret",
        "connect_timeout": 60.0,
        "start_timeout": 60.0,
        "game_timeout": 3600.0,
    }


@pytest.mark.parametrize(
    "argv",
    [
        ["--help"],
        ["-h"],
        ["--version"],
        ["--quiet", "--host", "x"],
        ["--port", "many"],  # typer says what is wrong
        ["--port", "1", "--port", "2"],
        ["--hots", "x"],
        ["--host"],
        ["stray"],
        ["--install-completion"],
    ],
)
def test_anything_else_goes_to_typer(argv: list[str]) -> None:
    assert parse(rungame.run_game, argv) is None


def test_an_agent_without_its_name_goes_to_typer() -> None:
    assert parse(agent.agent, ["--team", "T"]) is None


def test_commands_with_checks_have_no_fast_path() -> None:
    def ranged(n: Annotated[int, typer.Option(min=1)] = 1) -> None: ...

    def flagged(on: Annotated[bool, typer.Option()] = False) -> None: ...

    def plain(n: Annotated[int, typer.Option()] = 1) -> None: ...

    assert fastpath._params(plain) is not None
    assert fastpath._params(ranged) is None
    assert fastpath._params(flagged) is None
