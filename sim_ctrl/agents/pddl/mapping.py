"""Translate dispatched PDDL actions into skill strings, as ROSPlan's interface does.

The PDDL agent's dispatcher calls `ActionMapping.translate` for each action of
a plan that a robot executes: it passes the operator name and the parameter
bindings, and sends the returned skill string (docs/protocol.md) to the robot. This is
the translation of rc11-sim-ctrl's ``rosplan_interface_behaviorengine``:
a mapping from operator name to a skill string template, loaded from
YAML; `ActionMapping.packaged` loads the one shipped for our domain
(``action_mapping.yaml`` beside this module; its plain lines are read
without PyYAML, which a pddl agent's process then never imports).

Template syntax. Text outside substitutions is copied as is. A
substitution ``?(varname)M`` is replaced by the value of the operator
parameter ``varname`` (named without its ``?``) converted by the modifier M:

- ``s``: the value in double quotes, as is; ``S``: quoted and upper-cased.
- ``y``: the value as a symbol, as is, without quotes; ``Y``: upper-cased.
- ``i``: the value as an integer (``"3"`` and ``"3.0"`` give ``3``; a
  fraction is truncated toward zero, as C++ ``std::stol`` does).
- ``f``: the value as a float, written as Python's ``repr`` writes one
  (``0.0``, ``3.0``, ``6.5``).

Before the modifier applies, the value may pass through a chain of regular
expression steps: ``?(var/pattern/replace/|/pattern2/replace2/|...)M``. Each
step replaces every match of ``pattern`` in the current value with
``replace``, as C++ ``std::regex_replace`` does, matching case-insensitively
because PDDL is case-insensitive. Patterns are ECMAScript regular expressions
as far as Python's `re` reads them the same way (compiled with ``re.ASCII`` so
that ``\\d``, ``\\w`` and ``\\b`` mean what they mean in ECMAScript). The
replacement follows the ECMAScript rules (ECMA-262 5.1, §15.5.4.11): ``$$`` is
a dollar sign, ``$&`` the whole match, "$" and a backquote the text before
the match, ``$'`` the text after it, ``$n`` and ``$nn`` capture groups 1-99
(an unmatched group gives ""); every other character, a backslash included,
is literal. Two digits after ``$`` name group nn if the pattern has that many
groups, else ``$n`` is group n followed by the second digit as a literal (the
rule of ECMAScript engines; libstdc++ would always read two digits);
``$0``, ``$00`` and a group number beyond the pattern's groups stay literal
text. As the rc11-sim-ctrl documentation
says, a pattern or replacement may contain neither ``/`` nor ``|``, not even
after a backslash. An empty pattern is rejected: it would match between
every two characters.

Values are used as given: ROSPlan passes them in lower case, and
this module does not change their case except through ``S`` and ``Y``. A
literal ``?(`` cannot be written in a template.

Templates are parsed and their regexes compiled when the mapping is built,
so a broken template fails at load time, not in the middle of a game.
"""

from __future__ import annotations

import importlib.resources
import logging
import math
import os
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

_log = logging.getLogger(__name__)

PACKAGED_MAPPING = "action_mapping.yaml"
"""File name of the mapping for our domain, shipped in this package."""

MODIFIERS = "sSyYif"
"""The substitution modifiers of ROSPlan's action mapping, in its documented order."""

# Reading rc11-sim-ctrl's PDF. Its enter-field example is typeset as
#     drive_into_field{team=? (team-color)S,
#     wait=? (r||R-1/0.0/||R-2/3.0/||R-3/6.0/)f}
# The space after "?" and the doubled pipe are typesetting artefacts: the
# general form the rc11-sim-ctrl documentation gives is ?(var/pattern/replace/|...), which makes the
# example ?(r/R-1/0.0/|/R-2/3.0/|/R-3/6.0/)f, and the original implementation
# (Fawkes' ActionSkillMapping) writes ?(r|/R-1/0.0/|/R-2/3.0/|/R-3/6.0/)f,
# where each step is "|/pattern/replace/" and "||" is how "|/" came out in
# print. All three forms are accepted and mean the same: the first step may
# open with "/" or "|/", later steps open with "|/", and "||" is read as "|/".
# None of this is ambiguous because a pattern may not contain "|". Spaces or
# tabs between "?" and "(" are skipped; "?" has no other use in rc11-sim-ctrl's
# skill strings.
_STEP_OPENERS = ("|/", "||")
_GAP = " \t"
_PLAIN_ENTRY = re.compile(r"([a-z][a-z0-9]*(?:-[a-z0-9]+)*): '([^'\x00-\x1f\x7f-\x9f]*)'")
"""A line ``operator: 'template'``: a plain key and a single-quoted scalar without quotes."""
_YAML_WORDS = frozenset({"y", "n", "yes", "no", "on", "off", "true", "false", "null"})
"""Plain keys YAML 1.1 reads as booleans or null, not as strings."""


def _plain_entries(text: str) -> dict[str, str] | None:
    """The mapping `yaml.safe_load` reads from `text` if every line is plain, else None.

    Plain: blank lines, whole-line comments and ``operator: 'template'``
    lines with distinct keys (what the packaged file holds); anything else
    is left to PyYAML.
    """
    entries: dict[str, str] = {}
    for line in text.splitlines():
        stripped = line.strip()
        if not stripped or line.startswith("#"):
            continue
        match = _PLAIN_ENTRY.fullmatch(line)
        if match is None or match[1] in entries or match[1] in _YAML_WORDS:
            return None
        entries[match[1]] = match[2]
    return entries or None


_PARAMETER_NAME = re.compile(r"[A-Za-z0-9_-]+")
_INTEGER = re.compile(r"[+-]?[0-9]+")
_DIGITS = "0123456789"
# ECMAScript regexes have no multi-line or verbose mode by default and read
# \d, \w, \s and \b as ASCII classes; matching ignores case.
_REGEX_FLAGS = re.IGNORECASE | re.ASCII
# Replacement tokens other than literal text and group numbers (0 is $&).
_BEFORE_MATCH = -1
_AFTER_MATCH = -2


class MappingError(ValueError):
    """A template that cannot be parsed, or an action that cannot be translated.

    A permanent error: the message names the operator, the template and what
    to fix.
    """


@dataclass(frozen=True)
class _Step:
    """One ``/pattern/replace/`` step of a regex chain."""

    pattern: re.Pattern[str]
    # Literal text, group numbers (0 for the whole match), _BEFORE_MATCH and
    # _AFTER_MATCH, in order.
    replacement: tuple[str | int, ...]

    def apply(self, value: str) -> str:
        return self.pattern.sub(self._expand, value)

    def _expand(self, match: re.Match[str]) -> str:
        pieces: list[str] = []
        for token in self.replacement:
            if isinstance(token, str):
                pieces.append(token)
            elif token == _BEFORE_MATCH:
                pieces.append(match.string[: match.start()])
            elif token == _AFTER_MATCH:
                pieces.append(match.string[match.end() :])
            else:
                pieces.append(match.group(token) or "")
        return "".join(pieces)


@dataclass(frozen=True)
class _Substitution:
    """One ``?(var...)M`` of a template."""

    source: str
    variable: str
    steps: tuple[_Step, ...]
    modifier: str


_Part = str | _Substitution


class ActionMapping:
    """Operator name to skill string template, with the §9.3 translation.

    Args:
        templates: PDDL operator name, in lower case as ROSPlan passes it, to
            skill string template.

    Raises:
        MappingError: An operator name is empty or not in lower case, a
            template is not a string, or a template does not parse (see the
            module docstring for the syntax).
    """

    def __init__(self, templates: Mapping[str, str]) -> None:
        self._templates: dict[str, str] = {}
        self._parts: dict[str, tuple[_Part, ...]] = {}
        for operator, template in templates.items():
            if not isinstance(operator, str) or not operator.strip():
                raise MappingError(f"operator name must be a non-empty string, got {operator!r}")
            if operator != operator.lower():
                raise MappingError(
                    f"operator {operator!r}: ROSPlan passes operator names in lower case, "
                    f"so this entry could never match; write {operator.lower()!r}"
                )
            if not isinstance(template, str):
                raise MappingError(
                    f"operator {operator!r}: the template must be a string, "
                    f"got {type(template).__name__} {template!r}"
                )
            self._parts[operator] = _parse_template(operator, template)
            self._templates[operator] = template

    @classmethod
    def from_yaml(cls, text: str, *, source: str = "<string>") -> ActionMapping:
        """Build a mapping from a YAML document of ``operator: template`` entries.

        Args:
            text: The YAML text; its top level must be a mapping.
            source: Where the text came from, for error messages.

        Returns:
            The mapping.

        Raises:
            MappingError: The text is not YAML, its top level is not a mapping
                of strings to strings, or a template does not parse.
        """
        data: Any = _plain_entries(text)
        if data is None:
            import yaml  # only for what _plain_entries does not read (~10 ms of import)

            try:
                data = yaml.safe_load(text)
            except yaml.YAMLError as e:
                raise MappingError(f"{source}: not valid YAML: {e}") from e
        if not isinstance(data, dict):
            raise MappingError(
                f"{source}: expected a mapping of operator name to skill string template, "
                f"got {type(data).__name__}"
            )
        try:
            return cls(data)
        except MappingError as e:
            raise MappingError(f"{source}: {e}") from e

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ActionMapping:
        """Read a mapping from a YAML file (see `from_yaml`).

        Args:
            path: The file to read, UTF-8.

        Returns:
            The mapping.

        Raises:
            MappingError: The file cannot be read, or see `from_yaml`.
        """
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as e:
            raise MappingError(f"cannot read action mapping {os.fspath(path)!r}: {e}") from e
        return cls.from_yaml(text, source=os.fspath(path))

    @classmethod
    def packaged(cls) -> ActionMapping:
        """Load the mapping shipped for our domain, `PACKAGED_MAPPING`.

        Returns:
            The mapping.

        Raises:
            MappingError: The packaged file is broken (a bug in this package).
        """
        resource = importlib.resources.files(__package__ or "sim_ctrl.agents.pddl")
        text = resource.joinpath(PACKAGED_MAPPING).read_text(encoding="utf-8")
        return cls.from_yaml(text, source=PACKAGED_MAPPING)

    @property
    def operators(self) -> tuple[str, ...]:
        """The operator names that have a template, sorted."""
        return tuple(sorted(self._templates))

    @property
    def templates(self) -> Mapping[str, str]:
        """Operator name to template, read-only."""
        return MappingProxyType(self._templates)

    def __contains__(self, operator: object) -> bool:
        return operator in self._templates

    def __len__(self) -> int:
        return len(self._templates)

    def __iter__(self) -> Iterator[str]:
        return iter(self._templates)

    def __repr__(self) -> str:
        return f"ActionMapping({self._templates!r})"

    def variables(self, operator: str) -> frozenset[str]:
        """The parameter names an operator's template refers to.

        Useful to check a domain against the mapping: each must be a
        parameter of the operator.

        Args:
            operator: The operator name.

        Returns:
            The parameter names, without ``?``.

        Raises:
            MappingError: No template for `operator`.
        """
        return frozenset(
            part.variable for part in self._lookup(operator) if isinstance(part, _Substitution)
        )

    def translate(self, operator: str, args: Mapping[str, str]) -> str:
        """Turn a dispatched action into its skill string.

        Args:
            operator: The PDDL operator name, e.g. "move".
            args: Parameter name (without ``?``) to value, e.g.
                ``{"r": "r-1", "from": "start", "to": "c-bs-i"}``. ROSPlan
                passes values in lower case; they are used as given.

        Returns:
            The skill string, e.g. ``ppgoto{place="C-BS-I"}``.

        Raises:
            MappingError: No template for `operator`; the template refers to
                a parameter not in `args`; a value is not a string, or is not
                a number where ``i`` or ``f`` needs one.
        """
        pieces: list[str] = []
        for part in self._lookup(operator):
            if isinstance(part, str):
                pieces.append(part)
            else:
                pieces.append(self._substitute(operator, part, args))
        skill = "".join(pieces)
        _log.debug("translated %s %s -> %s", operator, dict(args), skill)
        return skill

    def _lookup(self, operator: str) -> tuple[_Part, ...]:
        parts = self._parts.get(operator)
        if parts is None:
            known = ", ".join(self.operators) or "none"
            raise MappingError(
                f"no skill string template for operator {operator!r}; known operators: {known}"
            )
        return parts

    def _substitute(self, operator: str, part: _Substitution, args: Mapping[str, str]) -> str:
        def fail(problem: str) -> MappingError:
            return MappingError(
                f"operator {operator!r}, template {self._templates[operator]!r}: "
                f"{part.source}: {problem}"
            )

        if part.variable not in args:
            given = ", ".join(sorted(args)) or "none"
            raise fail(f"no value for parameter {part.variable!r}; parameters given: {given}")
        value = args[part.variable]
        if not isinstance(value, str):
            raise fail(
                f"the value of {part.variable!r} must be a string, got {type(value).__name__}"
            )
        for step in part.steps:
            value = step.apply(value)
        try:
            return _convert(value, part.modifier)
        except ValueError as e:
            raise fail(str(e)) from e


def _convert(value: str, modifier: str) -> str:
    """Apply a modifier to a (regex-processed) value; ValueError if i or f cannot."""
    if modifier == "s":
        return f'"{value}"'
    if modifier == "S":
        return f'"{value.upper()}"'
    if modifier == "y":
        return value
    if modifier == "Y":
        return value.upper()
    if modifier == "i":
        text = value.strip()
        if _INTEGER.fullmatch(text):
            # Exact for integers of any size, which a float would round.
            return str(int(text))
        return str(math.trunc(_to_number(value, "an integer")))
    return repr(_to_number(value, "a float"))


def _to_number(value: str, kind: str) -> float:
    problem = f"cannot convert {value!r} to {kind}"
    # float() would also take "1_000"; a PDDL or C++ number has no "_".
    if "_" in value:
        raise ValueError(problem)
    try:
        number = float(value)
    except ValueError:
        raise ValueError(problem) from None
    if not math.isfinite(number):
        raise ValueError(f"{problem}: not a finite number")
    return number


# --- parsing templates ---------------------------------------------------------


def _parse_template(operator: str, template: str) -> tuple[_Part, ...]:
    """Split a template into literal text and substitutions; MappingError if malformed."""
    parts: list[_Part] = []
    literal_start = 0
    pos = 0
    while (question := template.find("?", pos)) >= 0:
        opening = question + 1
        while opening < len(template) and template[opening] in _GAP:
            opening += 1
        if not template.startswith("(", opening):
            pos = question + 1
            continue
        if question > literal_start:
            parts.append(template[literal_start:question])
        substitution, pos = _SubstitutionParser(operator, template, question, opening + 1).parse()
        parts.append(substitution)
        literal_start = pos
    if literal_start < len(template):
        parts.append(template[literal_start:])
    return tuple(parts)


class _SubstitutionParser:
    """Reads one ``?(var<steps>)M`` whose "?" is at `start` and whose "(" precedes `pos`."""

    def __init__(self, operator: str, template: str, start: int, pos: int) -> None:
        self.operator = operator
        self.template = template
        self.start = start
        self.pos = pos

    def parse(self) -> tuple[_Substitution, int]:
        """Return the substitution and the index just after its modifier."""
        name = _PARAMETER_NAME.match(self.template, self.pos)
        if name is None:
            expected = "expected a parameter name (letters, digits, '_' or '-') after '?('"
            self._fail_unless_more(expected)
            raise self._error(f"{expected}, got {self.template[self.pos]!r}")
        self.pos = name.end()
        steps: list[_Step] = []
        while True:
            self._fail_unless_more(f"'?({name.group()}' is never closed with ')'")
            if self.template.startswith(")", self.pos):
                self.pos += 1
                break
            if self.template.startswith(_STEP_OPENERS, self.pos):
                self.pos += 2
            elif not steps and self.template.startswith("/", self.pos):
                self.pos += 1
            else:
                found = self.template[self.pos]
                raise self._error(
                    f"expected ')' or a regex step '|/pattern/replace/' at column "
                    f"{self.pos + 1}, got {found!r}"
                )
            steps.append(self._step())
        if self.pos >= len(self.template):
            raise self._error(f"missing modifier after ')', expected one of {' '.join(MODIFIERS)}")
        modifier = self.template[self.pos]
        if modifier not in MODIFIERS:
            raise self._error(
                f"unknown modifier {modifier!r} at column {self.pos + 1}, "
                f"expected one of {' '.join(MODIFIERS)}"
            )
        self.pos += 1
        source = self.template[self.start : self.pos]
        return _Substitution(source, name.group(), tuple(steps), modifier), self.pos

    def _step(self) -> _Step:
        """Read "pattern/replace/" (the opening "/" already consumed)."""
        step_start = self.pos
        pattern = self._field("pattern")
        replace = self._field("replacement")
        source = self.template[step_start - 1 : self.pos]
        if not pattern:
            raise self._error(
                f"empty pattern in regex step {source!r}: it would match between "
                "every two characters; give a pattern"
            )
        try:
            compiled = re.compile(pattern, _REGEX_FLAGS)
        except re.error as e:
            raise self._error(f"bad regular expression {pattern!r}: {e}") from e
        return _Step(compiled, _parse_replacement(replace, compiled.groups))

    def _field(self, what: str) -> str:
        """Read up to the next "/" and skip it; "|" and the end of the text are errors."""
        begin = self.pos
        while self.pos < len(self.template) and self.template[self.pos] not in "/|":
            self.pos += 1
        if self.pos >= len(self.template):
            raise self._error(
                f"regex step never closed: the {what} starting at column {begin + 1} "
                "needs a closing '/'"
            )
        if self.template[self.pos] == "|":
            raise self._error(
                f"the {what} starting at column {begin + 1} contains '|' at column "
                f"{self.pos + 1}; a pattern or replacement may contain neither '/' nor '|' "
            )
        text = self.template[begin : self.pos]
        self.pos += 1
        return text

    def _fail_unless_more(self, problem: str) -> None:
        if self.pos >= len(self.template):
            raise self._error(f"unterminated substitution: {problem}")

    def _error(self, problem: str) -> MappingError:
        return MappingError(
            f"operator {self.operator!r}, template {self.template!r}: substitution at "
            f"column {self.start + 1}: {problem}"
        )


def _parse_replacement(replace: str, groups: int) -> tuple[str | int, ...]:
    """Tokenise an ECMAScript replacement for a pattern with `groups` capture groups."""
    tokens: list[str | int] = []
    literal: list[str] = []

    def emit(token: int) -> None:
        if literal:
            tokens.append("".join(literal))
            literal.clear()
        tokens.append(token)

    i = 0
    while i < len(replace):
        char = replace[i]
        after = replace[i + 1] if i + 1 < len(replace) else ""
        if char != "$" or not after:
            literal.append(char)
            i += 1
        elif after == "$":
            literal.append("$")
            i += 2
        elif after == "&":
            emit(0)
            i += 2
        elif after == "`":
            emit(_BEFORE_MATCH)
            i += 2
        elif after == "'":
            emit(_AFTER_MATCH)
            i += 2
        elif after in _DIGITS:
            two = replace[i + 1 : i + 3]
            if len(two) == 2 and two[1] in _DIGITS and 1 <= int(two) <= groups:
                emit(int(two))
                i += 3
            elif 1 <= int(after) <= groups:
                emit(int(after))
                i += 2
            else:
                # No such group: "$" and the digits stay literal text.
                literal.append("$")
                i += 1
        else:
            literal.append("$")
            i += 1
    if literal:
        tokens.append("".join(literal))
    return tuple(tokens)
