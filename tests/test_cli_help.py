"""Every command's help follows the conventions (sim_ctrl.cli.app): defaults
shown, exit codes and examples in the epilog, --version, --quiet, shell
completion; and the same concept has the same spelling everywhere.

The commands are found by walking the `sim-ctrl` app and every console
script in pyproject.toml, so a new command is checked without editing this test.
"""

from __future__ import annotations

import importlib
import re
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import typer
from typer.testing import CliRunner

from sim_ctrl import __version__
from sim_ctrl.cli.main import app as sim_ctrl_app

runner = CliRunner()
PYPROJECT = Path(__file__).parent.parent / "pyproject.toml"
SHARED = {"help", "version", "quiet", "install_completion", "show_completion"}


def console_scripts() -> dict[str, str]:
    return dict(tomllib.loads(PYPROJECT.read_text())["project"]["scripts"])


def script_app(name: str, target: str) -> typer.Typer:
    """The typer app a console script runs: the module's Typer named `name` (a game's
    commands make theirs on first use, from a module `__getattr__`: sim_ctrl.cli.base)."""
    module = importlib.import_module(target.split(":")[0])
    if name == "sim-ctrl":
        return sim_ctrl_app
    apps = [
        value
        for value in (getattr(module, attribute) for attribute in dir(module))
        if isinstance(value, typer.Typer) and value.info.name == name
    ]
    assert len(apps) == 1, (
        f"{target}: the console script {name!r} needs one module-level app made with "
        f"sim_ctrl.cli.app.command_app(function, {name!r}), run by sim_ctrl.cli.app.run"
    )
    return apps[0]


def all_commands() -> Iterator[tuple[str, typer.Typer, list[str]]]:
    """(label, app, args before --help) for every console script and sim-ctrl subcommand."""
    for name, target in sorted(console_scripts().items()):
        if name != "sim-ctrl":
            yield name, script_app(name, target), []
    group = typer.main.get_command(sim_ctrl_app)
    for sub in sorted(group.commands):  # type: ignore[attr-defined]
        yield f"sim-ctrl {sub}", sim_ctrl_app, [sub]


COMMANDS = list(all_commands())


def click_command(app: typer.Typer, args: list[str]) -> Any:
    command = typer.main.get_command(app)
    for name in args:
        command = command.commands[name]  # type: ignore[attr-defined]
    return command


@pytest.mark.parametrize(("label", "app", "args"), COMMANDS, ids=[c[0] for c in COMMANDS])
def test_help_has_exit_codes_examples_and_the_shared_options(
    label: str, app: typer.Typer, args: list[str]
) -> None:
    result = runner.invoke(app, [*args, "--help"], prog_name=label.split()[0])
    assert result.exit_code == 0, result.output
    text = result.output
    assert "Exit codes:" in text, (
        f"{label}: decorate the command function with sim_ctrl.cli.app.documented(exit_codes=..., "
        "examples=...)"
    )
    assert re.search(r"^\s+0\s+\S", text, re.M), f"{label}: exit code 0 explained"
    examples = text.split("Examples:", 1)[1] if "Examples:" in text else ""
    command_word = label.split()[-1]
    assert any(command_word in line for line in examples.splitlines()), f"{label}: an example"
    for option in ("--version", "--quiet", "--help", "-h"):
        assert option in text, f"{label}: {option}"
    if not args:  # a subcommand completes through sim-ctrl's own --show-completion
        assert "--show-completion" in text, f"{label}: shell completion"
    assert "╭" not in text, f"{label}: plain help, no boxes"


@pytest.mark.parametrize(("label", "app", "args"), COMMANDS, ids=[c[0] for c in COMMANDS])
def test_every_option_with_a_default_shows_it(
    label: str, app: typer.Typer, args: list[str]
) -> None:
    command = click_command(app, args)
    ctx = command.make_context(label, [], resilient_parsing=True)
    for param in command.params:
        if param.param_type_name != "option" or param.name in SHARED or param.required:
            continue
        record = param.get_help_record(ctx)
        assert record is not None, f"{label} {param.opts}: no help"
        opts, help_text = record
        assert help_text.strip(), f"{label} {opts}: no help text"
        if param.default in (None, "") or (param.is_flag and param.default is False):
            continue  # nothing to show: the option is off unless given
        assert "default" in help_text, f"{label} {opts}: default {param.default!r} not shown"


def test_sim_ctrl_itself_has_completion_and_version() -> None:
    result = runner.invoke(sim_ctrl_app, ["--help"], prog_name="sim-ctrl")
    assert "--show-completion" in result.output and "--version" in result.output
    assert __version__ in runner.invoke(sim_ctrl_app, ["--version"]).output


@pytest.mark.parametrize(("label", "app", "args"), COMMANDS, ids=[c[0] for c in COMMANDS])
def test_version(label: str, app: typer.Typer, args: list[str]) -> None:
    result = runner.invoke(app, [*args, "--version"], prog_name=label.split()[0])
    assert result.exit_code == 0, result.output
    assert __version__ in result.output


def test_the_refbox_shows_every_default_and_env_var() -> None:
    result = runner.invoke(script_app("rcll-refbox", console_scripts()["rcll-refbox"]), ["--help"])
    flat = " ".join(result.output.split())
    for name in ("team-cyan", "seed", "time-mode", "start", "step-timeout", "control-key"):
        env = "RCLL_REFBOX_" + name.upper().replace("-", "_")
        assert f"--{name}" in flat and f"[env var: {env}]" in flat, name
    assert "[lockstep|realtime]" in flat and "[auto|manual]" in flat
    assert "[default: lockstep]" in flat and "[default: 4444]" in flat


def test_one_spelling_per_concept_with_aliases() -> None:
    """--tournament/-t and --team-cyan/--team-magenta wherever the concept appears."""
    for label, app, args in COMMANDS:
        command = click_command(app, args)
        opts = {opt for param in command.params for opt in getattr(param, "opts", [])}
        if any("tournament" in (param.name or "") for param in command.params):
            assert {"--tournament", "-t"} <= opts, f"{label}: --tournament and -t"
        if any(opt in opts for opt in ("--cyan", "--team-cyan", "--team")):
            assert "--team-cyan" in opts, f"{label}: --team-cyan"


def test_unknown_rule_names_list_the_valid_ones() -> None:
    result = runner.invoke(sim_ctrl_app, ["play", "--rule", "robot_sped=1"])
    assert result.exit_code == 2
    assert "unknown rules setting(s) robot_sped" in result.output
    assert "robot_speed" in result.output and "prepare_loss_probability" in result.output


def test_quiet_prints_only_results(tmp_path: Path) -> None:
    report = tmp_path / "g.json"
    args = ["play", "--rule", "production_time=30", "--report", str(report)]
    loud = runner.invoke(sim_ctrl_app, args)
    quiet = runner.invoke(sim_ctrl_app, [*args, "--quiet"])
    assert loud.exit_code == quiet.exit_code == 0
    assert "seed 1:" in loud.output and quiet.output == ""
    assert report.is_file()


@pytest.mark.parametrize(
    ("script", "args", "words"),
    [
        ("rcll-refbox", ["--port", "abc"], "Invalid value for '--port'"),
        ("sim-ctrl", ["play", "--team-cyan", "nope"], "unknown agent 'nope'"),
        ("create-sim-job", [], "name one tournament"),
        ("rcll-agent", ["greedy"], "name the team"),
    ],
)
def test_a_usage_error_is_one_line(script: str, args: list[str], words: str) -> None:
    import subprocess
    import sys

    result = subprocess.run(
        [str(Path(sys.executable).parent / script), *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], result.stderr
    assert lines[0].startswith(f"{script}") and "-h)" in lines[0]
