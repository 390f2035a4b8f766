"""What the commands share that needs no typer: help epilogs, `--quiet`, plain
output, the checks of report files and rules, and the console scripts' start.

A game starts four Python processes (eight with robot pods): rcll-refbox,
run-game and an rcll-agent per team or robot, each with a plain `--option
value` command line that `sim_ctrl.cli.fastpath` parses. Importing typer
(with click and what they pull in) is about a fifth of such a process's
start-up, so these commands' modules (`sim_ctrl.cli.refbox`, `.rungame`,
`.agent`) and this one use `typer`, a module that is imported on its first
use: when typer builds the command (`--help`, an unusual command line,
`sim-ctrl`), or for an error. `sim_ctrl.cli.app` is typer's side (the
shared options, `command_app`, `new_app`) and re-exports what is here;
`sim_ctrl.cli.options` re-exports the checks. tests/test_imports.py checks
that a game's processes never import typer.
"""

from __future__ import annotations

import functools
import json
import logging
import os
import sys
import types
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    import typer

    from sim_ctrl.sim.config import RulesConfig
else:
    typer = None  # replaced below: a module imported on first use

F = TypeVar("F", bound=Callable[..., Any])

EXIT_TEXT = "Exit codes:"
EXAMPLES_TEXT = "Examples:"


class LazyModule(types.ModuleType):
    """A stand-in for the module `name` that imports it on first attribute access."""

    def __getattr__(self, attribute: str) -> Any:
        __import__(self.__name__)
        return getattr(sys.modules[self.__name__], attribute)


if not TYPE_CHECKING:
    typer = LazyModule("typer")


# ---- help epilogs ------------------------------------------------------------------
def documented(
    exit_codes: dict[int, str], examples: Sequence[str], notes: str = ""
) -> Callable[[F], F]:
    """Attach the help epilog (exit codes, examples, optional notes) to a command function."""

    def attach(function: F) -> F:
        lines = ["\b", EXIT_TEXT]
        lines += [f"  {code:<3} {text}" for code, text in sorted(exit_codes.items())]
        lines += ["", "\b", EXAMPLES_TEXT, *(f"  {example}" for example in examples)]
        if notes:
            lines += ["", notes]
        function.__sim_ctrl_epilog__ = "\n".join(lines)  # type: ignore[attr-defined]
        return function

    return attach


def epilog_of(function: Callable[..., Any]) -> str | None:
    return getattr(function, "__sim_ctrl_epilog__", None)


# ---- output and --quiet ------------------------------------------------------------
_quiet = False


def quiet() -> bool:
    """Whether this invocation runs with --quiet (only results and errors)."""
    return _quiet


def set_quiet(value: bool) -> None:
    """Set by the --quiet option (sim_ctrl.cli.app)."""
    global _quiet
    _quiet = value


def echo(text: str, *, err: bool = False) -> None:
    """Print a line on stdout (or stderr) and flush it, as typer.echo does plain text."""
    stream = sys.stderr if err else sys.stdout
    stream.write(text + "\n")
    stream.flush()


def say(text: str, *, err: bool = False) -> None:
    """Print an informational line, unless --quiet."""
    if not _quiet:
        echo(text, err=err)


# ---- checks shared by the commands (sim_ctrl.cli.options re-exports them) ----------
@dataclass
class ParsedRules:
    config: RulesConfig
    overrides: dict[str, Any]


RULE_OPTION: dict[str, Any] = {
    "metavar": "KEY=VALUE",
    "help": "Change a rules setting (repeatable), e.g. --rule prepare_loss_probability=0; "
    "docs/rules.md lists them.",
    "show_default": False,
}
"""The settings of every command's `--rule` option (`typer.Option("--rule", **RULE_OPTION)`)."""


def parse_rules(settings: list[str]) -> ParsedRules:
    """Turn repeated `--rule KEY=VALUE` options into a checked RulesConfig.

    Values are read as JSON where they parse (numbers, lists, true/false),
    else as strings.

    Raises:
        typer.BadParameter: not KEY=VALUE, an unknown key or a bad value.
    """
    from sim_ctrl.sim.config import RulesConfig  # the refbox and `play` only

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
        echo(f"{command}: cannot write the report to {path}: {error.strerror}", err=True)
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
        echo(
            f"{command}: waiting for a refbox at {host}:{port} (up to {timeout:g} s, "
            f"--connect-timeout): {error.strerror or error}",
            err=True,
        )

    return notice


# ---- the console scripts' start ----------------------------------------------------
@functools.cache
def script_app(function: Callable[..., Any], name: str) -> typer.Typer:
    """The typer app of the console script `name` that is the one command `function`."""
    from sim_ctrl.cli.app import command_app

    return command_app(function, name)


def run_script(function: Callable[..., Any], name: str, level: int = logging.WARNING) -> None:
    """Run the console script `name` whose one command is `function`: logging as
    `NAME LEVEL: message` on stderr; a plain command line without typer
    (sim_ctrl.cli.fastpath), anything else (help, completion, a usage error)
    with typer, as `sim_ctrl.cli.app.run` runs the other scripts."""
    from sim_ctrl.cli.fastpath import run_plain

    logging.basicConfig(level=level, format=f"{name} %(levelname)s: %(message)s")
    if not run_plain(function, sys.argv[1:]):
        script_app(function, name)(prog_name=name)


def console_script(
    module: str, function: Callable[..., Any], name: str, app: str, level: int = logging.WARNING
) -> tuple[Callable[[], None], Callable[[str], Any], Callable[[], list[str]]]:
    """`main`, `__getattr__` and `__dir__` for the module `module` of a game's console
    script `name` (rcll-refbox, run-game, rcll-agent) whose one command is `function`.

    `main` runs the script (`run_script`); the module attribute `app`, the script's
    typer app (tests/test_cli_help finds it through `dir()`), is made on first use,
    so importing the module, as every game process does, imports no typer.
    """

    def main() -> None:
        run_script(function, name, level)

    def module_getattr(attribute: str) -> Any:
        if attribute == app:
            return script_app(function, name)
        raise AttributeError(f"module {module!r} has no attribute {attribute!r}")

    def module_dir() -> list[str]:
        return [*vars(sys.modules[module]), app]

    main.__doc__ = f"Console script `{name}`."
    module_getattr.__doc__ = f"`{app}`, the console script's typer app, made on first use."
    return main, module_getattr, module_dir
