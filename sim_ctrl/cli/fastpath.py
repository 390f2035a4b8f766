"""A fast path for the console scripts a game starts: plain command lines skip typer.

typer 0.29 coerces every parameter through pydantic: about 0.2 CPU s per
process start, and every tournament game starts four such processes
(rcll-refbox, run-game and one rcll-agent per team) with command lines of
plain `--option value` pairs. `run_plain(function, argv)` parses exactly
that kind of command line for a command whose parameters are all plain
typer options or arguments (str, int, float or Path, maybe None-able, no
callbacks, ranges or other checks), with their environment variables, and
calls the function. Whenever anything else is on the command line (`-h`,
`--version`, `--quiet`, an unknown option, a value that does not convert, a
repeated option, shell completion) or in the signature, it returns False
without running anything, and typer handles it as always. Called by
`sim_ctrl.cli.base.run_script` (rcll-refbox, run-game, rcll-agent) and
`sim_ctrl.cli.app.run` (the other one-command scripts).

It does not import typer: a game's processes never do (see
`sim_ctrl.cli.base`). The parameters are read from the command function's
annotations (strings, as every module of sim_ctrl.cli has `from __future__
import annotations`), evaluated with `_Describe` standing in for the module's
`typer`: `typer.Option(...)` and `typer.Argument(...)` then give what they
were called with. Anything else typer-specific in an annotation (a Context,
a file type) fails to evaluate: not plain.
"""

from __future__ import annotations

import functools
import inspect
import os
import sys
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

_PLAIN_TYPES: dict[Any, Callable[[str], Any]] = {str: str, int: int, float: float, Path: Path}
_COSMETIC = frozenset(
    {
        "metavar",
        "envvar",
        "autocompletion",
        "shell_complete",
        "show_default",
        "show_choices",
        "show_envvar",
        "help",
        "hidden",
        "rich_help_panel",
    }
)
"""Settings of typer.Option/Argument that do not change how a value is parsed."""


@dataclass(frozen=True)
class _Declared:
    """What an annotation's typer.Option(...) or typer.Argument(...) was called with."""

    option: bool
    positional: tuple[Any, ...]
    settings: dict[str, Any]


class _Describe:
    """Stands for `typer` while `_params` evaluates a command's annotations."""

    @staticmethod
    def Option(*positional: Any, **settings: Any) -> _Declared:
        return _Declared(True, positional, settings)

    @staticmethod
    def Argument(*positional: Any, **settings: Any) -> _Declared:
        return _Declared(False, positional, settings)


def _hints(function: Callable[..., Any]) -> dict[str, Any]:
    """The function's annotations, evaluated with `_Describe` as `typer`.

    It is put in the module's own namespace for the evaluation, since helpers
    of that module called in an annotation (the refbox's `_opt`) look `typer`
    up there; the module's `typer` is back when this returns.
    """
    namespace = function.__globals__
    missing = object()
    saved = namespace.get("typer", missing)
    namespace["typer"] = _Describe
    try:
        return typing.get_type_hints(function, include_extras=True)
    finally:
        if saved is missing:
            del namespace["typer"]
        else:
            namespace["typer"] = saved


@dataclass(frozen=True)
class _Param:
    name: str
    convert: Callable[[str], Any]
    option: bool
    names: tuple[str, ...]
    envvars: tuple[str, ...]
    default: Any
    required: bool
    multiple: bool = False
    """A repeatable option (`list[str] | None`): every occurrence, in order."""


def _plain_type(annotation: Any) -> Callable[[str], Any] | None:
    """The conversion of a plain type, maybe None-able; a list of str gives `list`."""
    if annotation == list[str] or annotation == list[str] | None:
        return list
    if annotation in _PLAIN_TYPES:
        return _PLAIN_TYPES[annotation]
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1 and args[0] in _PLAIN_TYPES:
            return _PLAIN_TYPES[args[0]]
    return None


@functools.cache
def _params(function: Callable[..., Any]) -> tuple[_Param, ...] | None:
    """The parameters, if every one is plain; None otherwise. Cached: the local
    backend's fork server reads the game commands' once for all its children."""
    try:
        target = inspect.unwrap(function)
        hints = _hints(target)
        signature = inspect.signature(target)
    except Exception:  # anything typer-specific (or wrong) in an annotation: typer's job
        return None
    params = []
    for name, parameter in signature.parameters.items():
        annotation = hints.get(name)
        if typing.get_origin(annotation) is not Annotated:
            return None
        base, *extras = typing.get_args(annotation)
        infos = [e for e in extras if isinstance(e, _Declared)]
        convert = _plain_type(base)
        if len(infos) != 1 or convert is None or len(infos) != len(extras):
            return None
        info = infos[0]
        if set(info.settings) - _COSMETIC:
            return None  # a callback, a range, a file check...: typer's job
        option = info.option
        if not option and info.positional:
            return None  # an Argument's default given as typer.Argument(value)
        names = tuple(info.positional) or (f"--{name.replace('_', '-')}",)
        if option and any(
            not isinstance(n, str) or not n.startswith("-") or "/" in n for n in names
        ):
            return None
        envvar = info.settings.get("envvar")
        envvars = (envvar,) if isinstance(envvar, str) else tuple(envvar or ())
        required = parameter.default is inspect.Parameter.empty
        multiple = convert is list
        if multiple and (not option or envvars or parameter.default is not None):
            return None
        params.append(
            _Param(name, convert, option, names, envvars, parameter.default, required, multiple)
        )
    return tuple(params)


def _parse(params: tuple[_Param, ...], argv: list[str]) -> dict[str, Any] | None:
    by_name = {n: p for p in params if p.option for n in p.names}
    positional = [p for p in params if not p.option]
    given: dict[str, str] = {}
    repeated: dict[str, list[str]] = {}
    loose: list[str] = []
    tokens = iter(argv)
    for token in tokens:
        if not token.startswith("-") or token == "-":
            loose.append(token)
            continue
        name, equals, value = token.partition("=")
        param = by_name.get(name)
        if param is None or param.name in given:
            return None  # --help, --version, --quiet, unknown or repeated
        if not equals:
            value = next(tokens, None)  # type: ignore[assignment]
            if value is None:
                return None
        if param.multiple:
            repeated.setdefault(param.name, []).append(value)
        else:
            given[param.name] = value
    if len(loose) != len(positional):
        return None
    given.update({p.name: value for p, value in zip(positional, loose, strict=True)})
    kwargs: dict[str, Any] = {}
    for param in params:
        if param.multiple:
            kwargs[param.name] = repeated.get(param.name)
            continue
        raw = given.get(param.name)
        if raw is None:
            raw = next((os.environ[e] for e in param.envvars if os.environ.get(e)), None)
        if raw is None:
            if param.required:
                return None
            kwargs[param.name] = param.default
            continue
        try:
            kwargs[param.name] = param.convert(raw)
        except ValueError:
            return None  # typer says what is wrong with it
    return kwargs


def run_plain(function: Callable[..., Any], argv: list[str]) -> bool:
    """Run `function` with `argv` parsed as typer would, if the command line is
    plain (see the module docstring); exits like typer's standalone mode.

    Returns:
        False when typer has to handle it: nothing was run, or the command
        raised a usage error (typer runs it again and says what is wrong).
    """
    if any(key.startswith("_") and key.endswith("_COMPLETE") for key in os.environ):
        return False  # shell completion
    params = _params(function)
    kwargs = None if params is None else _parse(params, argv)
    if kwargs is None:
        return False
    try:
        function(**kwargs)
    except Exception as error:
        typer = sys.modules.get("typer")  # a typer error means the command imported typer
        if typer is not None and isinstance(error, typer.Exit):
            sys.exit(error.exit_code)
        if typer is not None and isinstance(error, typer.Abort):
            print("Aborted!", file=sys.stderr, flush=True)
            sys.exit(1)
        if any(kind.__name__ == "UsageError" for kind in type(error).__mro__):
            # A bad parameter the command found itself (commands check their
            # parameters before doing anything): typer runs it again and words
            # the error as every command does.
            return False
        show = getattr(error, "show", None)  # another click exception: as click prints it
        code = getattr(error, "exit_code", None)
        if callable(show) and isinstance(code, int):
            show()
            sys.exit(code)
        raise
    return True
