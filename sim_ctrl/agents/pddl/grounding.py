"""Parse and ground the agent's problems fast, to exactly pyperplan's task.

`planner.Planner` plans every problem `problem.py` renders (about 20 per
game, each ~10 ms with pyperplan's parser and grounder). `Grounder` turns a
problem's text into a `GroundTask` that is fact for fact and operator for
operator the task `pyperplan.grounding.ground` builds from pyperplan's own
parse of the same text:

- operators: every assignment of typed objects (the domain's constants
  included) to an action's parameters whose static preconditions (predicates
  no action changes) hold in the initial state; preconditions without the
  statics, delete effects without the add effects, add effects without the
  preconditions; named "(action arg ...)";
- facts: everything the operators mention, and the goals; the initial state
  without the facts outside them;
- the relevance analysis: effects no path to the goal needs are dropped, and
  operators left without effects.

It only does it faster: a problem is read with one regular expression, and
static preconditions prune the parameters while they are assigned instead of
after. Facts are numbered in name order and operators kept in name order,
which is the order `search.py` needs. Text outside the plain shape the agent
renders (comments, other keywords, unknown names, anything pyperplan might
read differently) goes through pyperplan's parser and grounder instead
(`from_pyperplan`), so every problem gets pyperplan's task.
"""

from __future__ import annotations

import operator
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from pyperplan import grounding as pyperplan_grounding
from pyperplan.pddl.parser import Parser

_NAME = r"[a-z_][a-z0-9_-]*"
"""Object, type and predicate names the fast path reads (pyperplan lower-cases its input)."""
_ATOMS = rf"(?:\s*\(\s*{_NAME}(?:\s+{_NAME})*\s*\))*"
_PROBLEM = re.compile(
    rf"\s*\(\s*define\s*\(\s*problem\s+({_NAME})\s*\)"
    rf"\s*\(\s*:domain\s+({_NAME})\s*\)"
    rf"\s*\(\s*:objects((?:\s+(?:{_NAME}|-))*)\s*\)"
    rf"\s*\(\s*:init({_ATOMS})\s*\)"
    rf"\s*\(\s*:goal\s*\(\s*and({_ATOMS})\s*\)\s*\)\s*\)\s*"
)
"""The plain shape of a problem (the one `problem.py` renders)."""
_ATOM = re.compile(r"\(([^()]*)\)")


MADE_LIMIT = 20_000
"""Grounded operators one action's schema remembers before it starts over (a game
needs a few hundred per action)."""


class UnsupportedProblem(Exception):
    """The text is not in the plain shape the fast path reads: use pyperplan's."""


@dataclass(frozen=True)
class GroundTask:
    """A grounded STRIPS task with facts as numbers.

    Attributes:
        name: The problem's name.
        facts: Fact names, sorted: a fact's number is its index.
        init: The initial state (fact numbers).
        goals: Goal fact numbers, ascending.
        names: Operator names, sorted.
        pre: Per operator its precondition facts, ascending.
        add: Per operator its add effects, ascending.
        delete: Per operator its delete effects, ascending.
    """

    name: str
    facts: tuple[str, ...]
    init: frozenset[int]
    goals: tuple[int, ...]
    names: tuple[str, ...]
    pre: tuple[tuple[int, ...], ...]
    add: tuple[tuple[int, ...], ...]
    delete: tuple[tuple[int, ...], ...]

    def fact_names(self, ids: Iterable[int]) -> frozenset[str]:
        return frozenset(self.facts[i] for i in ids)


def _task(
    name: str,
    facts: Iterable[str],
    init: Iterable[str],
    goals: Iterable[str],
    operators: Iterable[tuple[str, Iterable[str], Iterable[str], Iterable[str]]],
) -> GroundTask:
    """Number the facts in name order and sort the operators by name."""
    ops = sorted(operators, key=lambda op: op[0])
    goal_set = frozenset(goals)
    order = sorted(facts)
    facts_in_init = set(init).intersection(order)
    index = {fact: i for i, fact in enumerate(order)}.__getitem__

    def ids(group: Iterable[str]) -> tuple[int, ...]:
        return tuple(sorted(map(index, group)))

    return GroundTask(
        name,
        tuple(order),
        frozenset(map(index, facts_in_init)),
        ids(goal_set),
        tuple(op[0] for op in ops),
        tuple(ids(op[1]) for op in ops),
        tuple(ids(op[2]) for op in ops),
        tuple(ids(op[3]) for op in ops),
    )


def from_pyperplan(task: Any) -> GroundTask:
    """The `GroundTask` of a task pyperplan grounded."""
    operators = [
        (op.name, op.preconditions, op.add_effects, op.del_effects) for op in task.operators
    ]
    return _task(task.name, task.facts, task.initial_state, task.goals, operators)


def _relevant(
    operators: Sequence[tuple[str, frozenset[str], frozenset[str], frozenset[str]]],
    goals: Iterable[str],
) -> list[tuple[str, frozenset[str], frozenset[str], frozenset[str]]]:
    """pyperplan's relevance analysis: effects that lead to the goals, and their operators.

    The same fixpoint as pyperplan's: an operator that adds or deletes a
    relevant fact makes its preconditions relevant.
    """
    relevant = set(goals)
    waiting = list(operators)
    changed = True
    while changed:
        changed = False
        left = []
        for op in waiting:
            if relevant.isdisjoint(op[2]) and relevant.isdisjoint(op[3]):
                left.append(op)
            else:
                size = len(relevant)
                relevant.update(op[1])
                changed = changed or len(relevant) != size
        waiting = left
    kept = []
    for name, pre, add, delete in operators:
        add, delete = add & relevant, delete & relevant
        if add or delete:
            kept.append((name, pre, add, delete))
    return kept


class Grounder:
    """Grounds problems over one domain (parsed once by pyperplan).

    Args:
        domain: pyperplan's parsed domain.
        domain_text: Its text, for the pyperplan fallback.
    """

    def __init__(self, domain: Any, domain_text: str) -> None:
        self.domain = domain
        self.domain_text = domain_text
        self.supertypes: dict[str, tuple[str, ...]] = {}
        for name, type_ in domain.types.items():
            chain = []
            while type_ is not None:
                chain.append(type_.name)
                type_ = type_.parent
            self.supertypes[name] = tuple(chain)
        self.constants = {name: type_.name for name, type_ in domain.constants.items()}
        self.arity = {name: len(p.signature) for name, p in domain.predicates.items()}
        changed = set()
        for action in domain.actions.values():
            changed |= {atom.name for atom in action.effect.addlist | action.effect.dellist}
        self.statics = frozenset(self.arity) - changed
        self.schemas = [self._schema(action) for action in domain.actions.values()]

    def _schema(self, action: Any) -> _Schema:
        params = [name for name, _types in action.signature]
        types = []
        for _name, param_types in action.signature:
            if len(param_types) != 1:
                raise UnsupportedProblem(f"{action.name}: a parameter of either types")
            types.append(param_types[0].name)

        def atoms(group: Iterable[Any]) -> list[tuple[str, tuple[int | str, ...]]]:
            return [
                (
                    atom.name,
                    tuple(params.index(arg) if arg in params else arg for arg, _ in atom.signature),
                )
                for atom in group
            ]

        return _Schema(
            action.name,
            tuple(types),
            atoms(atom for atom in action.precondition if atom.name in self.statics),
            atoms(atom for atom in action.precondition if atom.name not in self.statics),
            atoms(action.effect.addlist),
            atoms(action.effect.dellist),
        )

    # ---- reading ---------------------------------------------------------------
    def parse(self, text: str) -> tuple[str, dict[str, str], set[str], list[str]]:
        """Name, objects (name to type), initial facts and goal facts of a plain problem.

        Raises:
            UnsupportedProblem: Anything but the plain shape with known names.
        """
        match = _PROBLEM.fullmatch(text.lower())
        if match is None:
            raise UnsupportedProblem("not the plain problem shape")
        name, domain, objects_text, init_text, goal_text = match.groups()
        if domain != self.domain.name:
            raise UnsupportedProblem("another domain")
        objects: dict[str, str] = {}
        pending: list[str] = []
        words = objects_text.split()
        i = 0
        while i < len(words):
            if words[i] != "-":
                pending.append(words[i])
                i += 1
                continue
            type_ = words[i + 1] if i + 1 < len(words) else ""
            if type_ not in self.supertypes or not pending:
                raise UnsupportedProblem(f"type {type_!r}")
            for obj in pending:
                if obj in objects or obj in self.constants or obj in self.supertypes:
                    raise UnsupportedProblem(f"object {obj} twice")
                objects[obj] = type_
            pending = []
            i += 2
        if pending:
            raise UnsupportedProblem("objects without a type")
        known = {**self.constants, **objects}.keys()
        init = {self._fact(inner, known) for inner in _ATOM.findall(init_text)}
        goals = [self._fact(inner, known) for inner in _ATOM.findall(goal_text)]
        if not goals:
            raise UnsupportedProblem("no goal")
        return name, objects, init, goals

    def _fact(self, inner: str, known: Any) -> str:
        predicate, *args = inner.split()
        if self.arity.get(predicate) != len(args) or not known >= set(args):
            raise UnsupportedProblem(f"({inner}): unknown predicate or object")
        return f"({predicate}{''.join(' ' + arg for arg in args)})"

    # ---- grounding -------------------------------------------------------------
    def ground(self, text: str) -> GroundTask:
        """The task pyperplan would ground from `text`.

        Raises:
            Exception: Whatever pyperplan raises for a problem it cannot read.
        """
        try:
            parsed = self.parse(text)
        except UnsupportedProblem:
            return ground_with_pyperplan(self.domain, self.domain_text, text)
        return self._ground(*parsed)

    def _ground(
        self, name: str, objects: dict[str, str], init: set[str], goals: list[str]
    ) -> GroundTask:
        by_type: dict[str, set[str]] = {}
        for obj, type_ in {**objects, **self.constants}.items():
            for super_ in self.supertypes[type_]:
                by_type.setdefault(super_, set()).add(obj)
        statics: dict[str, list[tuple[str, ...]]] = {}
        for fact in init:
            predicate, *args = fact[1:-1].split(" ")
            if predicate in self.statics:
                statics.setdefault(predicate, []).append(tuple(args))
        candidates = _Candidates(statics)
        operators: list[tuple[str, frozenset[str], frozenset[str], frozenset[str]]] = []
        for schema in self.schemas:
            schema.ground(by_type, init, candidates, operators)
        facts: set[str] = set(goals)
        for _name, pre, add, delete in operators:
            facts |= pre | add | delete
        kept = _relevant(operators, goals)
        return _task(name, facts, init, goals, kept)


def ground_with_pyperplan(domain: Any, domain_text: str, text: str) -> GroundTask:
    """pyperplan's own parser and grounder (the reference, and the fallback)."""
    return from_pyperplan(pyperplan_task(domain, domain_text, text))


def pyperplan_task(domain: Any, domain_text: str, text: str) -> Any:
    """The pyperplan `Task` of problem `text` over `domain` (parsed from `domain_text`)."""
    parser = Parser(None)
    parser.domInput = domain_text
    parser.probInput = text
    return pyperplan_grounding.ground(parser.parse_problem(domain, read_from_file=False))


class _Candidates:
    """Objects a static fact allows for one argument, given some others (per problem)."""

    def __init__(self, statics: dict[str, list[tuple[str, ...]]]) -> None:
        self.statics = statics
        self.index: dict[tuple[str, tuple[int, ...], int], dict[tuple[str, ...], list[str]]] = {}

    def lookup(self, predicate: str, bound: tuple[int, ...], target: int) -> dict:
        key = (predicate, bound, target)
        index = self.index.get(key)
        if index is None:
            index = self.index[key] = {}
            for args in self.statics.get(predicate, ()):
                values = index.setdefault(tuple(args[i] for i in bound), [])
                if args[target] not in values:
                    values.append(args[target])
        return index


class _Atom:
    """A schema's atom compiled to a format string: `ground(values)` is the fact's name."""

    def __init__(self, predicate: str, slots: tuple[int | str, ...]) -> None:
        self.predicate = predicate
        self.slots = slots
        params = [slot for slot in slots if isinstance(slot, int)]
        self.params = tuple(params)
        parts = ["%s" if isinstance(slot, int) else slot.replace("%", "%%") for slot in slots]
        self.template = f"({predicate}{''.join(' ' + part for part in parts)})"
        if not params:
            self.template = self.template.replace("%%", "%")
        self.get = operator.itemgetter(*params) if params else None

    def ground(self, values: Sequence[str]) -> str:
        if self.get is None:
            return self.template
        return self.template % self.get(values)


_Slots = tuple[int | str, ...]


class _Schema:
    """An action compiled for grounding: its atoms as `_Atom`s, slots as parameter numbers.

    Parameters are assigned in order; the first static precondition that
    mentions a parameter offers its candidates (`_Candidates`), and a static
    precondition is checked as soon as its last parameter is assigned: the
    assignments that remain are exactly those whose static preconditions all
    hold, which is what pyperplan keeps.
    """

    def __init__(
        self,
        name: str,
        types: tuple[str, ...],
        static: list[tuple[str, _Slots]],
        pre: list[tuple[str, _Slots]],
        add: list[tuple[str, _Slots]],
        delete: list[tuple[str, _Slots]],
    ) -> None:
        self.name = name
        self.types = types
        self.name_template = f"({name}{' %s' * len(types)})"
        self.made: dict[tuple[str, ...], tuple[str, frozenset[str], frozenset[str], frozenset[str]]]
        self.made = {}
        """Operators by assignment: problems of one game share most of them."""
        self.pre = [_Atom(*atom) for atom in pre]
        self.add = [_Atom(*atom) for atom in add]
        self.delete = [_Atom(*atom) for atom in delete]
        compiled = [_Atom(*atom) for atom in static]
        self.fixed = [atom for atom in compiled if not atom.params]
        self.checks: list[list[_Atom]] = [[] for _ in types]
        for atom in compiled:
            if atom.params:
                self.checks[max(atom.params)].append(atom)
        self.offers: list[tuple[str, tuple[int, ...], int, _Slots] | None] = []
        for i in range(len(types)):
            best = None
            for predicate, slots in static:
                if i not in slots:
                    continue
                bound = tuple(
                    k for k, slot in enumerate(slots) if isinstance(slot, str) or slot < i
                )
                if best is None or len(bound) > len(best[1]):
                    best = (predicate, bound, slots.index(i), tuple(slots[k] for k in bound))
            self.offers.append(best)

    def ground(
        self,
        by_type: dict[str, set[str]],
        init: set[str],
        candidates: _Candidates,
        out: list[tuple[str, frozenset[str], frozenset[str], frozenset[str]]],
    ) -> None:
        """Append the operators of every assignment whose static preconditions hold."""
        if any(atom.template not in init for atom in self.fixed):
            return
        count = len(self.types)
        domains = [by_type.get(type_, set()) for type_ in self.types]
        offers = [
            None if offer is None else (candidates.lookup(*offer[:3]), offer[3])
            for offer in self.offers
        ]
        values: list[str] = [""] * count

        made = self.made
        if len(made) > MADE_LIMIT:
            made.clear()

        def assign(i: int) -> None:
            if i == count:
                assignment = tuple(values)
                op = made.get(assignment)
                if op is None:
                    op = made[assignment] = self._operator(values)
                out.append(op)
                return
            offer = offers[i]
            if offer is None:
                pool: Iterable[str] = domains[i]
            else:
                index, slots = offer
                found = index.get(tuple(values[k] if isinstance(k, int) else k for k in slots), ())
                pool = [obj for obj in found if obj in domains[i]]
            checks = self.checks[i]
            for obj in pool:
                values[i] = obj
                for atom in checks:
                    if atom.ground(values) not in init:
                        break
                else:
                    assign(i + 1)

        assign(0)

    def _operator(
        self, values: list[str]
    ) -> tuple[str, frozenset[str], frozenset[str], frozenset[str]]:
        pre = frozenset([atom.ground(values) for atom in self.pre])
        add = frozenset([atom.ground(values) for atom in self.add])
        delete = frozenset([atom.ground(values) for atom in self.delete]) - add
        return self.name_template % tuple(values), pre, add - pre, delete
