"""Skill strings as the robots receive them: parse, check and print them back.

Agents command a robot with the Lua skill strings (docs/protocol.md), such as
``bring_product_to{place="C-RS1", side="input", slide=true}``. The simulated
robot calls `parse_and_validate` on every string it is sent and executes the
returned `SkillCall`; a `SkillError` is the agent's fault and becomes a failed
skill, not a crash. `parse_skill` checks syntax only, `validate_skill` checks
names, types and values against the §8 skill table and normalises them, and
``str(call)`` gives the canonical string back, which always parses again.

The grammar is the small subset of a Lua table call that §8 uses: a name,
then ``{``, then ``key = value`` pairs separated by ``,`` or ``;`` (a trailing
separator allowed), then ``}``. Values are quoted strings, numbers, ``true``
and ``false``. Whether a place exists is the simulator's business, not this
module's.
"""

from __future__ import annotations

import difflib
import functools
import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal, NoReturn

from sim_ctrl.protocol.messages import NUMBER_TYPES
from sim_ctrl.protocol.vocabulary import MachineSide, ShelfSpot, Team

_log = logging.getLogger(__name__)

ArgValue = str | int | float | bool
"""What a skill argument can hold: a Lua string, number or boolean."""

MAX_SKILL_LENGTH = 1024
"""Longest accepted skill string, characters: a message is limited to 1 KB (docs/protocol.md)."""

MAX_WAIT = 300.0
"""Longest `wait` of drive_into_field, seconds; more is taken to be an agent bug."""

# How much of a long skill string an error message shows on each side of the
# caret, characters: enough context to find the spot, short enough for a log.
_EXCERPT_RADIUS = 60

_WHITESPACE = frozenset(" \t\n\r\f\v")
_IDENT_START = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz_")
# ASCII only: str.isdigit() also accepts digits such as "²" that int() rejects.
_DIGITS = frozenset("0123456789")
_IDENT_CHARS = _IDENT_START | _DIGITS
_QUOTES = frozenset("\"'")
_ESCAPES: Mapping[str, str] = {'"': '"', "'": "'", "\\": "\\", "n": "\n", "r": "\r", "t": "\t"}
_ESCAPE_OF: Mapping[str, str] = {"\\": "\\\\", '"': '\\"', "\n": "\\n", "\r": "\\r", "\t": "\\t"}
_ESCAPE_TABLE = {ord(char): escaped for char, escaped in _ESCAPE_OF.items()}
"""`_ESCAPE_OF` for str.translate (one pass in C)."""


class SkillError(ValueError):
    """A skill string that cannot be executed; the base of the errors below."""


class SkillSyntaxError(SkillError):
    """The text is not a skill call of the supported Lua subset.

    Attributes:
        text: The whole text that was parsed.
        position: 0-based index of the offending character or token;
            ``len(text)`` when the text ends too early.
        reason: What was wrong, without the position.
    """

    def __init__(self, text: str, position: int, reason: str) -> None:
        # All three go to the base so that the exception survives pickling
        # (a process pool hands errors back that way).
        super().__init__(text, position, reason)
        self.text = text
        self.position = position
        self.reason = reason

    def __str__(self) -> str:
        line, caret = _excerpt(self.text, self.position)
        return f"{self.reason} at column {self.position + 1}\n  {line}\n  {caret}"


class SkillArgumentError(SkillError):
    """A well-formed call that names an unknown skill or has bad arguments.

    Attributes:
        skill: The skill name as given.
        argument: The argument at fault, or None when the fault is the skill
            name or a combination of arguments.
    """

    def __init__(self, message: str, skill: str = "", argument: str | None = None) -> None:
        super().__init__(message, skill, argument)
        self.message = message
        self.skill = skill
        self.argument = argument

    def __str__(self) -> str:
        return self.message


@dataclass(frozen=True, eq=False)
class SkillCall:
    """One skill invocation: a name and its arguments, in the order given.

    Two calls are equal when names, arguments and argument types match, so
    ``wait=1`` differs from ``wait=1.0`` and ``slide=true`` from ``slide=1``
    (plain dict equality would not tell them apart).

    Attributes:
        name: The skill name, e.g. "ppgoto".
        args: Argument name to value; a private copy of what was passed.
    """

    name: str
    args: Mapping[str, ArgValue]

    def __post_init__(self) -> None:
        # Reject what str() could not print as a parseable skill string, so
        # that str(call) always parses back to an equal call.
        if not isinstance(self.name, str) or not _is_identifier(self.name):
            raise ValueError(f"skill name must be an identifier, got {self.name!r}")
        args = dict(self.args)
        for key, value in args.items():
            if not isinstance(key, str) or not _is_identifier(key):
                raise ValueError(f"argument name must be an identifier, got {key!r}")
            if not isinstance(value, str | int | float | bool):
                raise TypeError(
                    f"argument {key!r} must be a str, int, float or bool, "
                    f"got {type(value).__name__}"
                )
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"argument {key!r} must be a finite number, got {value!r}")
        object.__setattr__(self, "args", args)

    def __str__(self) -> str:
        inner = ", ".join(f"{key}={_format_value(value)}" for key, value in self.args.items())
        return f"{self.name}{{{inner}}}"

    def _key(self) -> tuple[str, frozenset[tuple[str, type, ArgValue]]]:
        return self.name, frozenset((k, type(v), v) for k, v in self.args.items())

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SkillCall):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())


def parse_skill(text: str) -> SkillCall:
    """Parse a skill string without checking names or values.

    Args:
        text: A skill string such as ``ppgoto{place="C-BS-I"}``, at most
            `MAX_SKILL_LENGTH` characters.

    Returns:
        The call with its arguments in the order given.

    Raises:
        SkillSyntaxError: The text is not a call of the supported Lua subset,
            or is too long; `position` points at the offending character.
        SkillArgumentError: An argument is given twice.
        SkillError: `text` is not a string.
    """
    if not isinstance(text, str):
        raise SkillError(f"a skill call must be a string, got {type(text).__name__}")
    if len(text) > MAX_SKILL_LENGTH:
        raise SkillSyntaxError(
            text,
            MAX_SKILL_LENGTH,
            f"skill string is {len(text)} characters long, "
            f"the limit is {MAX_SKILL_LENGTH} (docs/protocol.md)",
        )
    return _Parser(text).call()


def validate_skill(call: SkillCall) -> SkillCall:
    """Check a parsed call against the skills and normalise it.

    Normalisation upper-cases `team`, `shelf` and `command`, lower-cases
    `side`, makes `wait` a float, adds the defaults ``wait=0.0`` and
    ``slide=false``, and orders the arguments as §8 lists them. Validating a
    normalised call returns an equal call.

    Args:
        call: A call as returned by `parse_skill` (or built directly).

    Returns:
        A new, normalised call.

    Raises:
        SkillArgumentError: Unknown skill; unknown, missing or badly typed
            argument; a value out of range or not among the allowed ones; a
            forbidden combination. The message names the skill and the
            argument and says what is allowed.
    """
    name = call.name
    spec = _SPECS.get(name)
    if spec is None:
        known = ", ".join(sorted(KNOWN_SKILLS))
        raise SkillArgumentError(
            f"unknown skill {name!r}{_did_you_mean(name, KNOWN_SKILLS)}; known skills: {known}",
            name,
        )
    for key in call.args:
        if key not in spec:
            allowed = ", ".join(spec)
            raise SkillArgumentError(
                f"{name}: unknown argument {key!r}{_did_you_mean(key, spec)}; "
                f"allowed arguments: {allowed}",
                name,
                key,
            )
    args: dict[str, ArgValue] = {}
    for key, arg in spec.items():
        if key in call.args:
            args[key] = arg.check(name, key, call.args[key])
        elif arg.required:
            raise SkillArgumentError(
                f"{name}: missing required argument {key!r} ({arg.describe()})", name, key
            )
        elif arg.default is not None:
            args[key] = arg.default
    for check in _COMBINATION_CHECKS.get(name, ()):
        check(args)
    return SkillCall(name, args)


def parse_and_validate(text: str) -> SkillCall:
    """Parse a skill string and validate it: what a robot runs on every command.

    Args:
        text: A skill string as an agent sent it.

    Returns:
        The normalised call (see `validate_skill`).

    Raises:
        SkillSyntaxError: See `parse_skill`.
        SkillArgumentError: See `parse_skill` and `validate_skill`.
        SkillError: `text` is not a string.
    """
    if isinstance(text, str):
        return _parse_and_validate_text(text)
    return _parse_and_validate(text)


@functools.lru_cache(maxsize=1024)
def _parse_and_validate_text(text: str) -> SkillCall:
    """`parse_and_validate` of a string, remembered: agents send the same few
    hundred skill strings over and over (only valid ones are kept; a
    `SkillCall` is immutable)."""
    return _parse_and_validate(text)


def _parse_and_validate(text: Any) -> SkillCall:
    try:
        return validate_skill(parse_skill(text))
    except SkillError as err:
        # The caller records the failure; this is only for tracing a game.
        _log.debug("rejected skill string %.80r: %s", text, err)
        raise


# --- parsing -----------------------------------------------------------------


class _Parser:
    """Recursive descent over one skill string; `pos` is the next character."""

    def __init__(self, text: str) -> None:
        self.text = text
        self.pos = 0

    def call(self) -> SkillCall:
        self._skip_whitespace()
        if self._at_end():
            self._fail("empty skill string, expected a skill name")
        name = self._identifier()
        if name is None:
            self._fail("expected a skill name (a letter or '_', then letters, digits or '_')")
        self._skip_whitespace()
        if self._peek() != "{":
            self._fail(f"expected '{{' after skill name {name!r}")
        self.pos += 1
        args: dict[str, ArgValue] = {}
        while True:
            self._skip_whitespace()
            if self._peek() == "}":
                break
            key_pos = self.pos
            key = self._identifier()
            if key is None:
                self._fail("expected an argument name or '}'")
            self._skip_whitespace()
            if self._peek() != "=":
                self._fail(f"expected '=' after argument name {key!r}")
            self.pos += 1
            self._skip_whitespace()
            value = self._value(key)
            if key in args:
                raise SkillArgumentError(
                    f"{name}: argument {key!r} is given twice (again at column {key_pos + 1}); "
                    "give each argument once",
                    name,
                    key,
                )
            args[key] = value
            self._skip_whitespace()
            separator = self._peek()
            if separator in (",", ";"):
                self.pos += 1
            elif separator != "}":
                self._fail(f"expected ',', ';' or '}}' after the value of {key!r}")
        self.pos += 1  # the closing brace
        self._skip_whitespace()
        if not self._at_end():
            self._fail("unexpected text after the closing '}'")
        return SkillCall(name, args)

    def _value(self, key: str) -> ArgValue:
        char = self._peek()
        if char in _QUOTES:
            return self._string()
        if char == "-" or char in _DIGITS:
            return self._number()
        if char in _IDENT_START:
            start = self.pos
            word = self._identifier()
            if word == "true":
                return True
            if word == "false":
                return False
            self._fail(
                f"bare word {word!r} is not a value for {key!r}; "
                f'quote strings, e.g. {key}="{word}"',
                start,
            )
        if char == "{":
            self._fail(f"nested tables are not supported (value of {key!r})")
        if char == "." and self._peek(1) in _DIGITS:
            self._fail("a number must start with a digit, e.g. 0.5")
        self._fail(f"expected a value for {key!r}: a quoted string, a number, true or false")

    def _string(self) -> str:
        start = self.pos
        quote = self.text[start]
        self.pos += 1
        chars: list[str] = []
        while True:
            char = self._peek()
            if char == "":
                self._fail("unterminated string", start)
            if char == quote:
                self.pos += 1
                return "".join(chars)
            if char in "\n\r":
                # As in Lua: a string stays on one line, a line break is written \n.
                self._fail("line break inside a string, write \\n instead")
            if char == "\\":
                escaped = self._peek(1)
                if escaped == "":
                    self._fail("unterminated string", start)
                if escaped not in _ESCAPES:
                    allowed = " ".join("\\" + e for e in _ESCAPES)
                    self._fail(f"unknown escape '\\{escaped}' in string; allowed: {allowed}")
                chars.append(_ESCAPES[escaped])
                self.pos += 2
                continue
            chars.append(char)
            self.pos += 1

    def _number(self) -> int | float:
        start = self.pos
        if self._peek() == "-":
            self.pos += 1
        self._digits("expected a digit after '-'")
        is_float = False
        if self._peek() == ".":
            is_float = True
            self.pos += 1
            self._digits("expected a digit after the decimal point")
        if self._peek() in ("e", "E"):
            is_float = True
            self.pos += 1
            if self._peek() in ("+", "-"):
                self.pos += 1
            self._digits("expected a digit in the exponent")
        literal = self.text[start : self.pos]
        char = self._peek()
        if char != "" and (char in _IDENT_CHARS or char == "."):
            self._fail(f"unexpected {char!r} in number {literal!r}")
        if not is_float:
            return int(literal)
        value = float(literal)
        if not math.isfinite(value):
            self._fail(f"number {literal!r} is too large", start)
        return value

    def _digits(self, reason: str) -> None:
        start = self.pos
        while self._peek() in _DIGITS:
            self.pos += 1
        if self.pos == start:
            self._fail(reason)

    def _identifier(self) -> str | None:
        """Consume an identifier and return it; None (consuming nothing) if there is none."""
        start = self.pos
        if self._peek() not in _IDENT_START:
            return None
        self.pos += 1
        while not self._at_end() and self.text[self.pos] in _IDENT_CHARS:
            self.pos += 1
        return self.text[start : self.pos]

    def _skip_whitespace(self) -> None:
        while not self._at_end() and self.text[self.pos] in _WHITESPACE:
            self.pos += 1

    def _peek(self, ahead: int = 0) -> str:
        """The character `ahead` places after `pos`, or "" past the end."""
        index = self.pos + ahead
        return self.text[index] if index < len(self.text) else ""

    def _at_end(self) -> bool:
        return self.pos >= len(self.text)

    def _fail(self, reason: str, position: int | None = None) -> NoReturn:
        where = self.pos if position is None else position
        if where >= len(self.text):
            reason += ", found the end of the text"
        raise SkillSyntaxError(self.text, where, reason)


def _excerpt(text: str, position: int) -> tuple[str, str]:
    """The text (cut around `position` if long) and a caret line under `position`."""
    start, end = 0, len(text)
    prefix = suffix = ""
    if len(text) > 2 * _EXCERPT_RADIUS:
        start = max(0, position - _EXCERPT_RADIUS)
        end = min(len(text), position + _EXCERPT_RADIUS)
        prefix = "..." if start > 0 else ""
        suffix = "..." if end < len(text) else ""
    # One display character per text character keeps the caret aligned.
    shown = "".join(_displayable(char) for char in text[start:end])
    caret = " " * (len(prefix) + position - start) + "^"
    return prefix + shown + suffix, caret


def _displayable(char: str) -> str:
    if char in _WHITESPACE:
        return " "
    return char if char.isprintable() else "?"


def _is_identifier(name: str) -> bool:
    return bool(name) and name[0] in _IDENT_START and all(c in _IDENT_CHARS for c in name)


def _format_value(value: ArgValue) -> str:
    # bool first: it is a subclass of int.
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)  # shortest exact form; "1e-05" and "3.0" parse back
    return '"' + value.translate(_ESCAPE_TABLE) + '"'


# --- validation --------------------------------------------------------------

_Kind = Literal["string", "number", "boolean"]


@dataclass(frozen=True)
class _Arg:
    """What one argument of a skill accepts and how it is normalised."""

    kind: _Kind
    required: bool = False
    default: ArgValue | None = None
    choices: tuple[str, ...] = ()
    """Allowed values after `case`; empty means any non-blank string."""
    case: Callable[[str], str] | None = None
    minimum: float | None = None
    maximum: float | None = None

    def describe(self) -> str:
        if self.kind == "boolean":
            return "true or false"
        if self.kind == "number":
            return f"a number of seconds from {self.minimum:g} to {self.maximum:g}"
        if self.choices:
            return f"one of {', '.join(self.choices)} (any letter case)"
        return "a non-empty string"

    def check(self, skill: str, key: str, value: ArgValue) -> ArgValue:
        """Return the normalised value or raise naming skill, argument and what is allowed."""

        def problem() -> SkillArgumentError:  # the message made only for a refusal
            text = f"{skill}: argument {key!r} must be {self.describe()}, got {_describe(value)}"
            return SkillArgumentError(text, skill, key)

        if self.kind == "boolean":
            if not isinstance(value, bool):
                raise problem()
            return value
        if self.kind == "number":
            if isinstance(value, bool) or not isinstance(value, NUMBER_TYPES):
                raise problem()
            try:
                number = float(value)
            except OverflowError:  # an integer literal of hundreds of digits
                raise problem() from None
            if self.minimum is not None and number < self.minimum:
                raise problem()
            if self.maximum is not None and number > self.maximum:
                raise problem()
            return number + 0.0  # turns -0.0 into 0.0
        if not isinstance(value, str):
            raise problem()
        if not self.choices:
            if not value.strip():
                raise problem()
            return value
        # ASCII only: "ı".upper() is "I", which would let odd spellings through.
        normalised = self.case(value) if self.case is not None and value.isascii() else value
        if normalised not in self.choices:
            raise problem()
        return normalised


def _describe(value: ArgValue) -> str:
    if isinstance(value, bool):
        return f"boolean {_format_value(value)}"
    if isinstance(value, int | float):
        return f"number {_format_value(value)}"
    return f"string {_format_value(value)}"


def _did_you_mean(word: str, candidates: frozenset[str] | Mapping[str, object]) -> str:
    close = difflib.get_close_matches(word.lower(), list(candidates), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _check_get_product_from(args: Mapping[str, ArgValue]) -> None:
    given = [key for key in ("shelf", "side") if key in args]
    if len(given) != 1:
        found = "both" if given else "neither"
        raise SkillArgumentError(
            "get_product_from: give exactly one of 'shelf' (a cap-station shelf spot) "
            f"or 'side' (a conveyor side), got {found}",
            "get_product_from",
        )


def _check_bring_product_to(args: Mapping[str, ArgValue]) -> None:
    if args.get("slide") is True and args.get("side") != "input":
        raise SkillArgumentError(
            "bring_product_to: argument 'slide' may be true only with side=\"input\" "
            f"(the slide is at a ring station's input), got side={_format_value(args['side'])}",
            "bring_product_to",
            "slide",
        )


_PLACE = _Arg("string", required=True)
_SIDES = tuple(side.value.lower() for side in MachineSide)

# The skill table of docs/protocol.md, arguments in the order §8 writes them.
_SPECS: Mapping[str, Mapping[str, _Arg]] = {
    "drive_into_field": {
        "team": _Arg(
            "string", required=True, choices=tuple(team.value for team in Team), case=str.upper
        ),
        "wait": _Arg("number", default=0.0, minimum=0.0, maximum=MAX_WAIT),
    },
    "ppgoto": {"place": _PLACE},
    "get_product_from": {
        "place": _PLACE,
        "shelf": _Arg("string", choices=tuple(spot.value for spot in ShelfSpot), case=str.upper),
        "side": _Arg("string", choices=_SIDES, case=str.lower),
    },
    "bring_product_to": {
        "place": _PLACE,
        "side": _Arg("string", required=True, choices=_SIDES, case=str.lower),
        "slide": _Arg("boolean", default=False),
    },
    "ax12gripper": {
        "command": _Arg("string", required=True, choices=("OPEN", "CLOSE"), case=str.upper),
    },
}

_COMBINATION_CHECKS: Mapping[str, tuple[Callable[[Mapping[str, ArgValue]], None], ...]] = {
    "get_product_from": (_check_get_product_from,),
    "bring_product_to": (_check_bring_product_to,),
}

KNOWN_SKILLS: frozenset[str] = frozenset(_SPECS)
"""The skill names of docs/protocol.md that robots execute."""
