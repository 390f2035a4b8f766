"""Planning in process: domain and problem text in, plan out.

The `pddl` agent calls `Planner.plan` with a problem from `problem.py`; the
planner parses the packaged domain (once) and the problem, grounds them and
runs a greedy best-first search with the FF heuristic (pyperplan's fastest
satisficing setup; plans need not be optimal, only quick: the game does not
advance while the agent thinks in process, but tournaments run many games).
It finds pyperplan's plan, but computes it with `grounding.py` and
`search.py` (numbered facts, a bucket-queue FF, each state's value once),
about three times faster; other searches and heuristics run pyperplan's own
code. Each step of the plan comes back with the domain's parameter names,
ready for the action mapping.
"""

from __future__ import annotations

import importlib
import importlib.resources
import logging
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pyperplan import grounding
from pyperplan.heuristics.lm_cut import LmCutHeuristic
from pyperplan.heuristics.relaxation import hAddHeuristic, hFFHeuristic, hMaxHeuristic
from pyperplan.pddl.parser import Parser

from sim_ctrl.agents.pddl.grounding import (
    Grounder,
    GroundTask,
    UnsupportedProblem,
    ground_with_pyperplan,
)
from sim_ctrl.agents.pddl.heuristic import OrderedFF
from sim_ctrl.agents.pddl.search import greedy_best_first

log = logging.getLogger(__name__)

PACKAGED_DOMAIN = "domain.pddl"
"""The domain shipped beside this module."""

PLAN_CACHE_SIZE = 256
"""Problems whose answers a planner remembers (a game plans about 20; an answer is
a few steps): the same problem again is answered without planning."""

_PROBLEM_NAME = re.compile(r"\(problem\s+[^\s()]+\s*\)")

SEARCHES: dict[str, str] = {
    "gbf": "greedy_best_first_search",
    "astar": "astar_search",
    "wastar": "weighted_astar_search",
    "ehs": "enforced_hillclimbing_search",
}
"""pyperplan searches the agent may use, by pyperplan's command-line names (to the
function in `pyperplan.search`, imported only for a planner that uses it: it
imports subprocess, ~10 ms of every pddl process's start)."""

HEURISTICS: dict[str, Callable[..., Any]] = {
    "hff": OrderedFF,
    "hff-pyperplan": hFFHeuristic,
    "hadd": hAddHeuristic,
    "hmax": hMaxHeuristic,
    "lmcut": LmCutHeuristic,
}
"""Heuristics by pyperplan's command-line names.

"hff" is `OrderedFF`, pyperplan's FF with hash-seed-free tie-breaking (the
agent's plans, and so its games, are the same in every process);
"hff-pyperplan" is pyperplan's own, whose ties follow the string hash seed.
"""


class PlanningError(Exception):
    """No plan: the problem does not parse, or its goal is unreachable.

    Permanent for that problem; the agent picks another goal or waits for the
    world to change.
    """


@dataclass(frozen=True)
class Step:
    """One action of a plan: the operator and its parameters (names without "?").

    The grounded precondition, add and delete facts come along so that
    `tidy` can reorder steps without breaking the plan.
    """

    operator: str
    args: dict[str, str]
    pre: frozenset[str] = frozenset()
    add: frozenset[str] = frozenset()
    delete: frozenset[str] = frozenset()

    def __str__(self) -> str:
        return f"({self.operator} {' '.join(self.args.values())})"


MACHINE_PROCESSES = frozenset(
    {
        "bs-dispense",
        "cs-retrieve-cap",
        "cs-mount-cap",
        "rs-mount-ring",
        "fulfill-order",
        "ds-consume",
    }
)
"""Operators the referee's machines perform: the dispatcher waits for them."""


def _independent(first: Step, second: Step) -> bool:
    """Whether `second` may run before `first` (adjacent steps, same end state)."""
    return not (
        first.add & second.pre
        or first.delete & second.pre
        or second.delete & first.pre
        or second.add & first.delete
        or second.delete & first.add
    )


def tidy(steps: list[Step]) -> list[Step]:
    """Make a sequential plan cheaper to execute without changing what it achieves.

    Machine processes move as late as they can (the robot drives on while a
    machine works, instead of waiting where the plan happened to put the
    process), and then a robot's back-to-back moves merge into one, so it
    never drives to a place only to leave it again.
    """
    plan = list(steps)
    for i in range(len(plan) - 1, -1, -1):
        if plan[i].operator not in MACHINE_PROCESSES:
            continue
        j = i
        while j + 1 < len(plan) and _independent(plan[j], plan[j + 1]):
            plan[j], plan[j + 1] = plan[j + 1], plan[j]
            j += 1
    merged: list[Step] = []
    for step in plan:
        if step.operator == "move" and step.args["from"] == step.args["to"]:
            continue
        previous = merged[-1] if merged else None
        if (
            previous is not None
            and step.operator == "move"
            and previous.operator == "move"
            and previous.args["r"] == step.args["r"]
        ):
            merged.pop()
            if previous.args["from"] != step.args["to"]:
                merged.append(Step("move", {**step.args, "from": previous.args["from"]}))
            continue
        merged.append(step)
    return merged


@dataclass
class PlannerStats:
    """Wall time spent planning, for the game report and benchmarks."""

    plans: int = 0
    failures: int = 0
    total_seconds: float = 0.0
    max_seconds: float = 0.0
    times: list[float] = field(default_factory=list)

    def record(self, seconds: float, ok: bool) -> None:
        self.plans += ok
        self.failures += not ok
        self.total_seconds += seconds
        self.max_seconds = max(self.max_seconds, seconds)
        self.times.append(seconds)

    def to_dict(self) -> dict[str, Any]:
        calls = self.plans + self.failures
        return {
            "plans": self.plans,
            "failures": self.failures,
            "mean_seconds": round(self.total_seconds / calls, 4) if calls else 0.0,
            "max_seconds": round(self.max_seconds, 4),
        }


def packaged_domain() -> str:
    """The text of the domain shipped with the agent."""
    resource = importlib.resources.files(__package__ or "sim_ctrl.agents.pddl")
    return resource.joinpath(PACKAGED_DOMAIN).read_text(encoding="utf-8")


class Planner:
    """pyperplan behind one method.

    With the default search and heuristic ("gbf", "hff") problems are
    grounded by `grounding.Grounder` and searched by `search.greedy_best_first`:
    pyperplan's task and pyperplan's plan, computed faster. Any other choice
    runs pyperplan's own grounding and search. Answers are remembered per
    problem (`PLAN_CACHE_SIZE`): the same problem text (whatever its name)
    gets the same answer without planning again.

    Args:
        domain: Domain text; None for the packaged domain.
        search_name: One of `SEARCHES`.
        heuristic_name: One of `HEURISTICS`.
        fast: False: pyperplan's grounding and search for "gbf" with "hff" too
            (the reference the fast path is compared with).

    Raises:
        PlanningError: The domain does not parse.
    """

    def __init__(
        self,
        domain: str | None = None,
        search_name: str = "gbf",
        heuristic_name: str = "hff",
        *,
        fast: bool = True,
    ) -> None:
        self.domain_text = domain if domain is not None else packaged_domain()
        self.search_name = SEARCHES[search_name]
        # Preferred operators (pyperplan's use_relaxed_plan): expand only the
        # actions of the relaxed plan; 2-10x faster on our problems.
        self.search_options = {"use_relaxed_plan": True} if search_name != "ehs" else {}
        self.heuristic = HEURISTICS[heuristic_name]
        self.fast = fast and search_name == "gbf" and heuristic_name == "hff"
        self.stats = PlannerStats()
        self.cache: dict[str, list[Step] | str] = {}
        """Problem text without its name to the plan, or the goals of a plan that failed."""
        try:
            self.domain = self._parser().parse_domain(read_from_file=False)
        except Exception as e:  # pyperplan raises ParseError, SemanticError, KeyError...
            raise PlanningError(f"the domain does not parse: {e}") from e
        try:
            self.grounder: Grounder | None = Grounder(self.domain, self.domain_text)
        except UnsupportedProblem:
            self.grounder = None  # beyond the fast grounder: pyperplan grounds every problem
        self.parameters = {
            name: [param.lstrip("?") for param, _types in action.signature]
            for name, action in self.domain.actions.items()
        }

    def _parser(self, problem: str = "") -> Parser:
        parser = Parser(None)
        parser.domInput = self.domain_text
        parser.probInput = problem
        return parser

    def ground(self, problem: str) -> Any:
        """Parse and ground `problem` with pyperplan: a pyperplan `Task`.

        Raises:
            PlanningError: The problem does not parse or ground.
        """
        try:
            parsed = self._parser(problem).parse_problem(self.domain, read_from_file=False)
            return grounding.ground(parsed)
        except Exception as e:
            raise PlanningError(f"the problem does not parse: {e}") from e

    def ground_fast(self, problem: str) -> GroundTask:
        """`ground`'s task, numbered (`grounding.GroundTask`).

        Raises:
            PlanningError: The problem does not parse or ground.
        """
        try:
            if self.grounder is None:
                return ground_with_pyperplan(self.domain, self.domain_text, problem)
            return self.grounder.ground(problem)
        except Exception as e:
            raise PlanningError(f"the problem does not parse: {e}") from e

    def plan(self, problem: str) -> list[Step]:
        """Find a plan for `problem` (PDDL text over the agent's domain).

        Returns:
            The steps in order; empty if the goal already holds.

        Raises:
            PlanningError: The problem does not parse, or there is no plan.
        """
        start = time.perf_counter()
        ok = False
        try:
            steps = self._plan_fast(problem) if self.fast else self._plan_pyperplan(problem)
            ok = True
            return steps
        finally:
            seconds = time.perf_counter() - start
            self.stats.record(seconds, ok)
            log.debug("planning took %.3f s (%s)", seconds, "ok" if ok else "failed")

    def _plan_pyperplan(self, problem: str) -> list[Step]:
        task = self.ground(problem)
        if task.goal_reached(task.initial_state):
            return []
        task.operators.sort(key=lambda operator: operator.name)  # hash-order free
        search = getattr(importlib.import_module("pyperplan.search"), self.search_name)
        solution = search(task, self.heuristic(task), **self.search_options)
        if solution is None:
            raise PlanningError(f"no plan for {task.name} (goal {sorted(task.goals)})")
        return [
            self._step(op.name, op.preconditions, op.add_effects, op.del_effects) for op in solution
        ]

    def _plan_fast(self, problem: str) -> list[Step]:
        match = _PROBLEM_NAME.search(problem)
        key = problem[: match.start()] + problem[match.end() :] if match else problem
        known = self.cache.get(key)
        if known is None:
            known = self._search(self.ground_fast(problem))
            if len(self.cache) >= PLAN_CACHE_SIZE:
                self.cache.clear()
            self.cache[key] = known
        if isinstance(known, str):
            name = match.group(0)[len("(problem") : -1].strip().lower() if match else "?"
            raise PlanningError(f"no plan for {name} (goal {known})")
        return list(known)

    def _search(self, task: GroundTask) -> list[Step] | str:
        """The plan, or (no plan) the goals to name in the error."""
        if set(task.goals) <= task.init:
            return []
        solution = greedy_best_first(task)
        if solution is None:
            return str([task.facts[goal] for goal in task.goals])
        return [
            self._step(
                task.names[op],
                task.fact_names(task.pre[op]),
                task.fact_names(task.add[op]),
                task.fact_names(task.delete[op]),
            )
            for op in solution
        ]

    def _step(
        self, operator: str, pre: frozenset[str], add: frozenset[str], delete: frozenset[str]
    ) -> Step:
        name, *values = operator.strip("()").split()
        return Step(
            name,
            dict(zip(self.parameters[name], values, strict=True)),
            frozenset(pre),
            frozenset(add),
            frozenset(delete),
        )
