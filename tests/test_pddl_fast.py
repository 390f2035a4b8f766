"""The pddl agent's fast planning path gives pyperplan's tasks and plans, exactly.

`Planner` grounds with `sim_ctrl.agents.pddl.grounding` and searches with
`sim_ctrl.agents.pddl.search`; `Planner(fast=False)` runs pyperplan's own
parser, grounder and greedy best-first search with `OrderedFF`. Both are
given every problem the agents plan in two real games (pddl against pddl and
against greedy), and must agree on every task, every FF value and relaxed
plan along the way, and every plan or failure. The whole game under
different hash seeds is tests/test_pddl_determinism.py.
"""

from __future__ import annotations

import re

import pytest
from pyperplan.search import searchspace

from sim_ctrl.agents import make_agent
from sim_ctrl.agents.pddl.agent import PddlAgent
from sim_ctrl.agents.pddl.grounding import UnsupportedProblem, ground_with_pyperplan
from sim_ctrl.agents.pddl.heuristic import OrderedFF
from sim_ctrl.agents.pddl.planner import Planner, PlanningError
from sim_ctrl.agents.pddl.search import FastFF
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.sim.variants import rules


def recording_planner(problems: list[str]) -> Planner:
    planner = Planner()
    plan = planner.plan

    def recorded(problem: str) -> list:
        problems.append(problem)
        return plan(problem)

    planner.plan = recorded  # type: ignore[method-assign]
    return planner


@pytest.fixture(scope="module")
def problems() -> list[str]:
    """Every problem the pddl agents plan in two games (about 60)."""
    out: list[str] = []
    for seed, opponent in ((3, "pddl"), (5, "greedy")):
        other = PddlAgent(planner=recording_planner(out)) if opponent == "pddl" else None
        Game(
            seed,
            TeamSetup("A", other or make_agent(opponent), agent_name=opponent),
            TeamSetup("B", PddlAgent(planner=recording_planner(out)), agent_name="pddl"),
            rules("default"),
        ).play()
    assert len(out) > 30
    return out


@pytest.fixture(scope="module")
def planner() -> Planner:
    return Planner()


def unreachable(problem: str) -> str:
    """The problem with a goal no action achieves (nothing makes a machine BROKEN)."""
    machine = re.search(r"\((mps-state) (\S+) ", problem)
    assert machine is not None
    return re.sub(r"\(:goal .*", f"(:goal (and (mps-state {machine.group(2)} broken))))", problem)


def test_the_fast_grounder_builds_pyperplans_task(problems: list[str], planner: Planner) -> None:
    grounder = planner.grounder
    assert grounder is not None
    for problem in problems:
        grounder.parse(problem)  # the agent's problems take the fast path
        reference = ground_with_pyperplan(planner.domain, planner.domain_text, problem)
        assert grounder.ground(problem) == reference


def test_fast_plans_and_failures_are_pyperplans(problems: list[str]) -> None:
    fast, reference = Planner(), Planner(fast=False)
    failures = 0
    for problem in [*problems, unreachable(problems[0]), unreachable(problems[-1])]:
        try:
            expected: list | str = reference.plan(problem)
        except PlanningError as e:
            expected = str(e)
            failures += 1
        try:
            got: list | str = fast.plan(problem)
        except PlanningError as e:
            got = str(e)
        assert got == expected, problem
    assert failures >= 2
    assert fast.stats.plans == reference.stats.plans


def test_ff_values_and_relaxed_plans_are_ordered_ffs(problems: list[str], planner: Planner) -> None:
    for problem in problems[::3]:
        task = planner.ground(problem)
        task.operators.sort(key=lambda operator: operator.name)
        fast_task = planner.ground_fast(problem)
        ordered, fast = OrderedFF(task), FastFF(fast_task)
        ids = {name: i for i, name in enumerate(fast_task.facts)}
        states, frontier = [task.initial_state], [task.initial_state]
        for _ in range(3):  # the states three steps around the initial one
            frontier = [succ for state in frontier for _, succ in task.get_successor_states(state)]
            states += frontier[:40]
        for state in states:
            node = searchspace.make_root_node(state)
            numbered = frozenset(ids[fact] for fact in state)
            assert fast.value(numbered) == ordered(node)
            value, plan = ordered.calc_h_with_plan(node)
            fast_value, fast_plan = fast.value_and_plan(numbered)
            assert fast_value == value
            names = None if fast_plan is None else {fast_task.names[op] for op in fast_plan}
            assert names == plan


def test_text_beyond_the_plain_shape_is_grounded_by_pyperplan(
    problems: list[str], planner: Planner
) -> None:
    problem = problems[0]
    commented = problem.replace("(:init", "; the state\n  (:INIT", 1)
    assert planner.grounder is not None
    with pytest.raises(UnsupportedProblem):
        planner.grounder.parse(commented)
    reference = ground_with_pyperplan(planner.domain, planner.domain_text, problem)
    assert planner.ground_fast(commented) == reference
    with pytest.raises(PlanningError, match="does not parse"):
        planner.ground_fast(problem.replace("(:init", "(:init (no-such-predicate x)"))


def test_the_same_problem_under_another_name_gets_the_same_answer(problems: list[str]) -> None:
    planner = Planner()
    first = planner.plan(problems[1])
    renamed = re.sub(r"\(problem \S+\)", "(problem renamed-7)", problems[1])
    assert planner.plan(renamed) == first and len(planner.cache) == 1
    impossible = unreachable(problems[1])
    for name in ("first-1", "second-2"):
        text = re.sub(r"\(problem \S+\)", f"(problem {name})", impossible)
        with pytest.raises(PlanningError, match=f"no plan for {name} "):
            planner.plan(text)
    assert planner.stats.plans == 2 and planner.stats.failures == 2


def test_a_domain_the_fast_grounder_does_not_read_is_planned_by_pyperplan() -> None:
    domain = """(define (domain tiny) (:requirements :strips :typing)
      (:types a b)
      (:predicates (p ?x - (either a b)) (q ?x - (either a b)))
      (:action go :parameters (?x - (either a b))
        :precondition (p ?x) :effect (and (q ?x) (not (p ?x)))))"""
    planner = Planner(domain=domain)
    assert planner.grounder is None
    problem = """(define (problem t) (:domain tiny) (:objects x - a y - b)
      (:init (p x) (p y)) (:goal (and (q x) (q y))))"""
    assert [str(step) for step in planner.plan(problem)] == ["(go x)", "(go y)"]
