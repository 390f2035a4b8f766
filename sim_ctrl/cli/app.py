"""What every command of the command line shares: `--version`, `--quiet`,
`-h/--help`, shell completion, plain (not boxed) help and errors, and a help
epilog with the exit codes and examples.

Each command function is decorated with `documented(...)`; `command_app`
makes the console script's app of one command, and `App.command` (the
`sim-ctrl` app is an `App`) builds every command with `Command`, which adds
`--version` and `--quiet`, and with the function's epilog. Called by every module of
`sim_ctrl.cli`; `tests/test_cli_help.py` walks every command's help.

What needs no typer (`documented`, `say`, `quiet`) is defined in
`sim_ctrl.cli.base` and re-exported here: a game's processes (rcll-refbox,
run-game, rcll-agent) import that module, never this one, unless typer has
to build their command (`--help`, an unusual command line, an error).

Help texts follow one convention: defaults as `[default: X]`, environment
variables as `[env var: NAME]` (both printed by typer/click from the option),
choices as `[a|b]`.
"""

from __future__ import annotations

import functools
import logging
import sys
from collections.abc import Callable
from typing import Annotated, Any, TypeVar

import typer
from typer._click.exceptions import UsageError  # typer 0.29 vendors click (pinned)
from typer.core import TyperCommand

from sim_ctrl import __version__
from sim_ctrl.cli.base import (
    EXAMPLES_TEXT,
    EXIT_TEXT,
    documented,
    epilog_of,
    quiet,
    say,
    set_quiet,
)

__all__ = [
    "CONTEXT_SETTINGS",
    "EXAMPLES_TEXT",
    "EXIT_TEXT",
    "App",
    "Command",
    "OneLineUsageError",
    "command_app",
    "console_command",
    "documented",
    "epilog_of",
    "new_app",
    "quiet",
    "run",
    "say",
    "show_version",
]

F = TypeVar("F", bound=Callable[..., Any])

CONTEXT_SETTINGS: dict[str, Any] = {"help_option_names": ["-h", "--help"], "max_content_width": 100}


def _set_quiet(ctx: typer.Context, value: bool) -> bool:
    """The --quiet callback: `say` prints nothing and logging shows errors only,
    until the command ends (in-process callers, e.g. tests, get their level back)."""
    set_quiet(bool(value))
    ctx.call_on_close(lambda: set_quiet(False))  # an in-process caller's next command is loud
    if value:
        root = logging.getLogger()
        previous = root.level
        root.setLevel(logging.ERROR)
        ctx.call_on_close(lambda: root.setLevel(previous))
    return value


def show_version(ctx: typer.Context, value: bool) -> None:
    """The --version callback: print `NAME (sim_ctrl) VERSION` and exit 0."""
    if value and not ctx.resilient_parsing:
        typer.echo(f"{ctx.find_root().info_name or 'sim-ctrl'} (sim_ctrl) {__version__}")
        raise typer.Exit(0)


@functools.cache
def _shared_params() -> tuple[Any, ...]:
    """--quiet and --version as typer builds them (from a template function),
    not passed to the command functions."""
    template = typer.Typer(add_completion=False)

    @template.command()
    def shared(
        quiet: Annotated[
            bool,
            typer.Option(
                "--quiet", "-q", callback=_set_quiet, help="Print only results and errors."
            ),
        ] = False,
        version: Annotated[
            bool,
            typer.Option(
                "--version",
                is_eager=True,
                callback=show_version,
                help="Print the version and exit.",
            ),
        ] = False,
    ) -> None:
        """Only a source of the shared options."""

    params = tuple(
        p for p in typer.main.get_command(template).params if p.name in ("quiet", "version")
    )
    for param in params:
        param.expose_value = False
    return params


class OneLineUsageError(UsageError):
    """A usage error printed as one line on stderr: `command: what to fix (-h for help)`."""

    def __init__(self, error: UsageError, command: str) -> None:
        super().__init__(f"{command}: {error.format_message()} (see {command} -h)")
        self.exit_code = error.exit_code

    def show(self, file: Any = None) -> None:
        typer.echo(self.message, err=True)


class Command(TyperCommand):
    """A typer command with the options every sim_ctrl command has, whose usage
    errors (a bad option value, a missing argument) are one line."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        names = {name for param in self.params for name in getattr(param, "opts", [])}
        self.params += [p for p in _shared_params() if not names & set(p.opts)]

    def make_context(self, info_name: Any, args: Any, parent: Any = None, **extra: Any) -> Any:
        try:
            return super().make_context(info_name, args, parent=parent, **extra)
        except OneLineUsageError:
            raise
        except UsageError as error:
            path = error.ctx.command_path if error.ctx is not None else str(info_name)
            raise OneLineUsageError(error, path) from error

    def invoke(self, ctx: Any) -> Any:
        try:
            return super().invoke(ctx)
        except OneLineUsageError:
            raise
        except UsageError as error:
            raise OneLineUsageError(error, ctx.command_path) from error


class App(typer.Typer):
    """A typer app whose commands are `Command`s with their `documented` epilog,
    so `app.command("name")(function)` gives every command the shared options."""

    def command(
        self, name: str | None = None, *, cls: type[TyperCommand] | None = None, **kwargs: Any
    ) -> Callable[[F], F]:
        def decorator(function: F) -> F:
            kwargs.setdefault("epilog", epilog_of(function))
            parent = super(App, self).command(name, cls=cls or Command, **kwargs)
            return parent(function)

        return decorator


def new_app(**kwargs: Any) -> App:
    """A typer app with the shared settings (plain help, completion, -h)."""
    return App(
        add_completion=True,
        pretty_exceptions_enable=False,
        rich_markup_mode=None,
        context_settings=CONTEXT_SETTINGS,
        **kwargs,
    )


def command_app(function: Callable[..., Any], name: str) -> App:
    """The app of a console script that is the one command `name`."""
    app = new_app(name=name)
    app.command(name)(function)
    return app


def console_command(function: Callable[..., Any], name: str) -> tuple[App, Callable[[], None]]:
    """The console script `name` whose one command is `function`: its app (the tests
    invoke it) and its `main` (pyproject.toml's entry point), which `run`s the app.
    The game's own scripts (rcll-refbox, run-game, rcll-agent) use
    `sim_ctrl.cli.base.console_script` instead, which makes the app only when it is
    needed, so a game process imports no typer; this module imports typer anyway."""
    app = command_app(function, name)

    def main() -> None:
        run(app, name)

    main.__doc__ = f"Console script `{name}`."
    return app, main


def run(app: typer.Typer, name: str, level: int = logging.WARNING) -> None:
    """Run a console script's app: logging as `NAME LEVEL: message` on stderr."""
    logging.basicConfig(level=level, format=f"{name} %(levelname)s: %(message)s")
    commands = app.registered_commands
    if len(commands) == 1 and not app.registered_groups and commands[0].callback is not None:
        from sim_ctrl.cli.fastpath import run_plain  # a game's plain command lines

        if run_plain(commands[0].callback, sys.argv[1:]):
            return
    app(prog_name=name)
