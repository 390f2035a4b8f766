"""Tests of the `pddl` agent: domain, problems, planner, dispatch, whole games.

The domain is parsed and grounded by pyperplan itself; problems are generated
from the world a real game hands its agents at production start; whole games
are played in process against the idle and greedy agents (STYLE: whole games
in tests). Seed sections: §8 operators, §9.3 dispatch.
"""

from __future__ import annotations

import copy
import dataclasses
import re

import pytest

from sim_ctrl.agents import make_agent
from sim_ctrl.agents.pddl.agent import PddlAgent, order_value
from sim_ctrl.agents.pddl.goals import Job
from sim_ctrl.agents.pddl.mapping import ActionMapping
from sim_ctrl.agents.pddl.planner import (
    MACHINE_PROCESSES,
    Planner,
    PlanningError,
    Step,
    packaged_domain,
    tidy,
)
from sim_ctrl.agents.pddl.problem import (
    BufferCapGoal,
    ClearGoal,
    DeliverGoal,
    FillSlideGoal,
    Knowledge,
    Piece,
    build_problem,
    robot_object,
)
from sim_ctrl.protocol.tasks import Task, TaskAgent
from sim_ctrl.protocol.world import Order, World
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.sim.skills import parse_and_validate

# The operators with the parameter lists the action mapping relies on.
SEED_OPERATORS = {
    "enter-field": ["r", "team-color"],
    "move": ["r", "from", "to"],
    "wp-get-shelf": ["r", "cc", "m", "spot"],
    "wp-get": ["r", "wp", "m", "side"],
    "wp-put": ["r", "wp", "m"],
    "wp-put-slide-cc": ["r", "wp", "m", "rs-before", "rs-after"],
    "wp-discard": ["r", "cc"],
}
BOOKKEEPING = {"approach"}


class WorldProbe(TaskAgent):
    """Keeps a copy of the world at the first production step and does nothing."""

    name = "probe"

    def __init__(self) -> None:
        super().__init__()
        self.snapshot: World | None = None

    def next_task(self, robot: str) -> Task | None:
        if self.snapshot is None:
            self.snapshot = copy.deepcopy(self.world)
        return None


@pytest.fixture(scope="module")
def planner() -> Planner:
    return Planner()


@pytest.fixture(scope="module")
def world() -> World:
    probe = WorldProbe()
    Game(1, TeamSetup("probe", probe), TeamSetup("idle", make_agent("idle"))).play()
    assert probe.snapshot is not None
    return probe.snapshot


def play(seed: int, cyan: str, magenta: str) -> tuple[dict, PddlAgent]:
    agent = make_agent(cyan)
    assert isinstance(agent, PddlAgent)
    report = Game(seed, TeamSetup(cyan, agent), TeamSetup(magenta, make_agent(magenta))).play()
    return report, agent


def kinds(step: Step) -> str:
    if step.operator in SEED_OPERATORS:
        return "skill"
    if step.operator.startswith("prepare-"):
        return "prepare"
    if step.operator in MACHINE_PROCESSES:
        return "process"
    assert step.operator in BOOKKEEPING, step.operator
    return "bookkeeping"


# ---- the domain -----------------------------------------------------------------
def test_domain_parses_with_the_seed_operator_signatures(planner: Planner) -> None:
    for operator, parameters in SEED_OPERATORS.items():
        assert planner.parameters[operator] == parameters, operator
    prepares = {name for name in planner.parameters if name.startswith("prepare-")}
    assert {"prepare-bs", "prepare-cs-retrieve", "prepare-cs-mount", "prepare-ds"} <= prepares
    assert "prepare-rs" in prepares
    assert set(planner.parameters) >= MACHINE_PROCESSES


def test_domain_stays_inside_what_pyperplan_supports() -> None:
    text = packaged_domain()
    code = "\n".join(line.partition(";")[0] for line in text.splitlines())
    assert re.search(r"\(:requirements :strips :typing\)", code)
    for unsupported in (":durative-action", ":functions", "either", "when", "forall", "or"):
        assert not re.search(rf"[(:]{unsupported}\s", code), unsupported
    preconditions = re.findall(r":precondition(.*?):effect", code, flags=re.S)
    assert preconditions and not any("(not" in p for p in preconditions)


def test_every_skill_operator_has_a_mapping_and_nothing_else_does(planner: Planner) -> None:
    mapping = ActionMapping.packaged()
    skills = {op for op in planner.parameters if op in SEED_OPERATORS}
    assert set(mapping.operators) == skills == set(SEED_OPERATORS)


def test_a_broken_domain_is_a_clear_planning_error() -> None:
    with pytest.raises(PlanningError, match="domain does not parse"):
        Planner(domain="(define (domain broken) (:action a :parameters (?x - nothing)))")


# ---- problems from the world ------------------------------------------------------
def test_fresh_game_problem_grounds_and_names_objects_for_the_mapping(
    world: World, planner: Planner
) -> None:
    order = min(world.orders.values(), key=lambda o: o.id)
    problem = build_problem(world, Knowledge(), ["C-R1"], DeliverGoal(order))
    task = planner.ground(problem.text)
    assert task.operators
    assert problem.names["r-1"] == "C-R1"
    assert problem.names["c-bs"] == "C-BS"
    assert problem.names["c-bs-o"] == "C-BS-O"
    assert "(robot-waiting r-1)" in problem.text  # not in the field yet
    assert f"(order-fulfilled o{order.id})" in problem.text


@pytest.mark.parametrize("robots", [["C-R1"], ["C-R1", "C-R2", "C-R3"]], ids=["1", "3"])
def test_fresh_game_c0_plan_uses_known_operators_and_translates(
    world: World, planner: Planner, robots: list[str]
) -> None:
    order = world.orders[1]  # the standing C0 order
    problem = build_problem(world, Knowledge(), robots, DeliverGoal(order))
    plan = tidy(planner.plan(problem.text))
    mapping = ActionMapping.packaged()
    assert {kinds(step) for step in plan} == {"skill", "prepare", "process", "bookkeeping"}
    for step in plan:
        if step.operator in mapping:
            parse_and_validate(mapping.translate(step.operator, step.args))
    operators = [step.operator for step in plan]
    assert operators[0] == "enter-field"
    assert operators[-1] == "fulfill-order"
    assert operators.index("cs-retrieve-cap") < operators.index("cs-mount-cap")


def test_every_goal_of_a_fresh_game_has_a_plan(world: World, planner: Planner) -> None:
    knowledge = Knowledge(slide={"C-RS1": 3, "C-RS2": 2}, cap_buffered={"C-CS1": "CAP_GREY"})
    goals = [DeliverGoal(order) for order in world.orders.values()]
    goals += [BufferCapGoal("C-CS2", "C-RS1"), BufferCapGoal("C-CS2"), FillSlideGoal("C-RS2")]
    for goal in goals:
        plan = planner.plan(build_problem(world, knowledge, ["C-R2"], goal).text)
        assert plan, goal
    assert planner.stats.failures == 0


def test_ring_order_plan_mounts_the_rings_in_order(world: World, planner: Planner) -> None:
    order = max(world.orders.values(), key=lambda o: len(o.ring_colors))
    assert len(order.ring_colors) == 3  # the C3 order is active from the start
    knowledge = Knowledge(slide={"C-RS1": 3, "C-RS2": 3}, cap_buffered={"C-CS1": "CAP_GREY"})
    knowledge.cap_buffered["C-CS2"] = "CAP_BLACK"
    plan = planner.plan(build_problem(world, knowledge, ["C-R1"], DeliverGoal(order)).text)
    rings = [step.args["col"].upper() for step in plan if step.operator == "rs-mount-ring"]
    assert tuple(rings) == order.ring_colors


def test_a_held_product_is_delivered_not_rebuilt(world: World, planner: Planner) -> None:
    order = world.orders[1]
    info = world.robots["C-R1"]
    robots = {**world.robots, "C-R1": type(info)(**{**info.__dict__, "holding": True})}
    holding = copy.copy(world)
    holding.robots = robots
    product = Piece(order.base_color, (), order.cap_color)
    knowledge = Knowledge(pieces={"C-R1": product})
    plan = planner.plan(build_problem(holding, knowledge, ["C-R1"], DeliverGoal(order)).text)
    operators = [step.operator for step in plan]
    assert "prepare-bs" not in operators and "wp-discard" not in operators
    assert operators[-2:] == ["wp-put", "fulfill-order"]


def test_a_machine_left_prepared_is_cleared_with_a_fresh_base(
    world: World, planner: Planner
) -> None:
    prepared_ds = dataclasses.replace(world.machines["C-DS"], state="PREPARED")
    stuck = copy.copy(world)
    stuck.machines = {**world.machines, "C-DS": prepared_ds}
    problem = build_problem(
        stuck, Knowledge(), ["C-R3"], ClearGoal("C-DS"), prepared={"C-DS": {"gate": 2}}
    )
    assert "(ds-prepared-gate c-ds gate-2)" in problem.text
    operators = [step.operator for step in planner.plan(problem.text)]
    assert "prepare-ds" not in operators
    assert operators[-2:] == ["wp-put", "ds-consume"]
    # An order for another gate cannot use it as it is.
    order = next(o for o in world.orders.values() if o.delivery_gate != 2 and not o.ring_colors)
    knowledge = Knowledge(cap_buffered={"C-CS1": "CAP_GREY", "C-CS2": "CAP_BLACK"})
    text = build_problem(
        stuck, knowledge, ["C-R3"], DeliverGoal(order), prepared={"C-DS": {"gate": 2}}
    ).text
    with pytest.raises(PlanningError):
        planner.plan(text)


def test_piece_progress_against_an_order() -> None:
    order = Order(9, "C2", "BASE_RED", ("RING_BLUE", "RING_GREEN"), "CAP_GREY", 1, 0, 0, 0, 900, 1)
    assert Piece("BASE_RED").progress(order) == 0
    assert Piece("BASE_RED", ("RING_BLUE",)).progress(order) == 1
    assert Piece("BASE_RED", ("RING_GREEN",)).progress(order) is None
    assert Piece("BASE_BLACK").progress(order) is None
    assert Piece("BASE_RED", ("RING_BLUE", "RING_GREEN"), "CAP_GREY").progress(order) == 2
    assert Piece("BASE_RED", ("RING_BLUE",), "CAP_GREY").progress(order) is None
    assert Piece(None).progress(order) is None


def test_robot_objects_follow_the_mapping_names() -> None:
    assert robot_object("C-R1") == "r-1"
    assert robot_object("M-R3") == "r-3"


# ---- the planner ------------------------------------------------------------------
def test_unreachable_goal_raises_planning_error(world: World, planner: Planner) -> None:
    order = world.orders[1]
    problem = build_problem(world, Knowledge(), ["C-R1"], DeliverGoal(order))
    # Without its BS the product has no base.
    text = problem.text.replace("(mps-state c-bs idle)", "(mps-state c-bs broken)")
    with pytest.raises(PlanningError, match="no plan"):
        planner.plan(text)
    with pytest.raises(PlanningError, match="does not parse"):
        planner.plan("(define (problem p) (:domain rcll-production-strips) (:objects x - nothing)")


def test_tidy_delays_machine_processes_and_merges_moves() -> None:
    def step(operator: str, args: dict[str, str], pre=(), add=(), delete=()) -> Step:
        return Step(operator, args, frozenset(pre), frozenset(add), frozenset(delete))

    plan = [
        step("wp-put", {"r": "r-1"}, add={"processing"}),
        step("rs-mount-ring", {"m": "rs"}, pre={"processing"}, add={"out"}),
        step("move", {"r": "r-1", "from": "rs-i", "to": "ds-i"}, pre={"at rs-i"}),
        step("move", {"r": "r-1", "from": "ds-i", "to": "rs-o"}, pre={"at ds-i"}),
        step("wp-get", {"r": "r-1"}, pre={"out", "at rs-o"}),
    ]
    tidied = tidy(plan)
    assert [s.operator for s in tidied] == ["wp-put", "move", "rs-mount-ring", "wp-get"]
    assert tidied[1].args == {"r": "r-1", "from": "rs-i", "to": "rs-o"}


# ---- whole games ------------------------------------------------------------------
@pytest.mark.parametrize("seed", [1, 2])
def test_pddl_scores_against_idle(seed: int) -> None:
    report, agent = play(seed, "pddl", "idle")
    assert report["agents"]["CYAN"]["status"] == "OK", report["agents"]["CYAN"]["message"]
    assert report["total-points"][0] > 0
    assert agent.errors == []
    delivered = [d for d in report["deliveries"] if d["team"] == "CYAN"]
    assert any(d["outcome"] == "in-window" for d in delivered)
    assert any(d["ring-colors"] for d in delivered)  # it builds products with rings too
    assert agent.planner.stats.failures == 0
    assert agent.planner.stats.max_seconds < 2.0  # pyperplan in process stays quick


def test_pddl_plays_magenta_against_greedy() -> None:
    agent = make_agent("pddl")
    assert isinstance(agent, PddlAgent)
    game = Game(3, TeamSetup("greedy", make_agent("greedy")), TeamSetup("pddl", agent))
    report = game.play()
    for team in ("CYAN", "MAGENTA"):
        assert report["agents"][team]["status"] == "OK", report["agents"][team]["message"]
    assert report["total-points"][1] > 0
    assert agent.errors == []


def test_order_value_follows_table_1(world: World) -> None:
    c0 = world.orders[1]
    assert order_value(world, c0, on_time=True) == 30
    assert order_value(world, c0, on_time=False) == 15
    c3 = next(o for o in world.orders.values() if len(o.ring_colors) == 3)
    steps = sorted(world.ring_requirements[color] for color in c3.ring_colors)
    expected = sum({0: 5, 1: 10, 2: 20}[n] for n in steps) + 80 + 10 + 20
    assert order_value(world, c3, on_time=True) == expected


def test_a_finished_product_is_still_worth_delivering_near_the_end(world: World) -> None:
    # A delivery that failed at a blocked DS side, 60 s before the end: only the
    # delivery is left, not a whole product (the goal was once dropped here and
    # the finished product thrown away for a cap).
    agent = PddlAgent()
    late = copy.copy(world)
    late.time = 240.0
    agent.world = late
    agent.production_end, agent.overtime = 300.0, 300.0
    order = world.orders[1]
    job = Job("C-R1", DeliverGoal(order))
    agent.knowledge.pieces["C-R1"] = Piece(order.base_color, order.ring_colors, order.cap_color)
    assert agent._still_wanted(job)
    agent.knowledge.pieces["C-R1"] = Piece(order.base_color, order.ring_colors, None)
    assert not agent._still_wanted(job)  # the cap is still to come: too late
