"""The navigation graph (docs/protocol.md) over the machine placements of rules §2."""

from __future__ import annotations

import heapq
import json
import math
import random
import time

import pytest

from sim_ctrl.protocol.vocabulary import MachineType, Team, machine_names
from sim_ctrl.sim.field import (
    ROBOT_RADIUS,
    START_SPOTS,
    WALL_CLEARANCE,
    MachinePlacement,
    inside_field,
    place_machines,
)
from sim_ctrl.sim.navgraph import NavGraph, NavGraphError, Path

SEEDS = range(200)


@pytest.fixture(scope="module")
def games() -> dict[int, tuple[dict[str, MachinePlacement], NavGraph]]:
    placements = {seed: place_machines(random.Random(seed)) for seed in SEEDS}
    t0 = time.perf_counter()
    graphs = {seed: NavGraph.build(p) for seed, p in placements.items()}
    elapsed = time.perf_counter() - t0
    print(f"\nnavgraph build: {1000 * elapsed / len(SEEDS):.2f} ms per game ({len(SEEDS)} games)")
    return {seed: (placements[seed], graphs[seed]) for seed in SEEDS}


@pytest.fixture
def graph(games: dict[int, tuple[dict[str, MachinePlacement], NavGraph]]) -> NavGraph:
    return games[0][1]


# --- independent geometry for the checks ---


Point = tuple[float, float]


def point_segment_distance(p: Point, a: Point, b: Point) -> float:
    dx, dy = b[0] - a[0], b[1] - a[1]
    length2 = dx * dx + dy * dy
    t = (
        0.0
        if length2 == 0
        else max(0.0, min(1.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / length2))
    )
    return math.hypot(p[0] - a[0] - t * dx, p[1] - a[1] - t * dy)


def cross(o: Point, a: Point, b: Point) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def segment_clearance(a: Point, b: Point, machine: MachinePlacement) -> float:
    """Distance from segment ab to the machine's footprint polygon (0 if they meet).

    Written from the footprint corners in world coordinates, independently of
    the builder's own test in the machine frame.
    """
    centre = (machine.x, machine.y)
    far = point_segment_distance(centre, a, b) - math.hypot(0.35, 0.175)
    if far > 1.0:  # cheaper bound for machines far away
        return far
    poly = machine.footprint()
    edges = list(zip(poly, poly[1:] + poly[:1], strict=True))
    if all(cross(p, q, a) >= 0 for p, q in edges):  # a inside (corners counter-clockwise)
        return 0.0
    for p, q in edges:
        if cross(a, b, p) * cross(a, b, q) < 0 and cross(p, q, a) * cross(p, q, b) < 0:
            return 0.0
    return min(
        *(point_segment_distance(c, a, b) for c in poly),
        *(point_segment_distance(a, p, q) for p, q in edges),
        *(point_segment_distance(b, p, q) for p, q in edges),
    )


def reachable(graph: NavGraph, start: str) -> set[str]:
    seen, stack = {start}, [start]
    while stack:
        for nxt, _ in graph.neighbours(stack.pop()):
            if nxt not in seen:
                seen.add(nxt)
                stack.append(nxt)
    return seen


def passable(graph: NavGraph, name: str) -> bool:
    """Machine sides and start spots end paths; nothing passes through them."""
    return not {"mps", "start"} & graph.nodes[name].properties.keys()


def dijkstra(graph: NavGraph, source: str) -> dict[str, float]:
    dist = {source: 0.0}
    queue = [(0.0, source)]
    while queue:
        d, node = heapq.heappop(queue)
        if d > dist[node] or (node != source and not passable(graph, node)):
            continue
        for nxt, cost in graph.neighbours(node):
            if d + cost < dist.get(nxt, math.inf):
                dist[nxt] = d + cost
                heapq.heappush(queue, (d + cost, nxt))
    return dist


def path_length(graph: NavGraph, path: Path) -> float:
    total = 0.0
    for a, b in zip(path.nodes, path.nodes[1:], strict=False):
        costs = dict(graph.neighbours(a))
        assert b in costs, f"{a} -> {b} is not an edge"
        total += costs[b]
    return total


# --- structure ---


def test_node_names_and_properties(graph: NavGraph) -> None:
    """docs/protocol.md: nodes for points of interest (machine sides, named as rc11-sim-ctrl's)
    and travel nodes; start spots of rules §2.3 hang off the team's entry node."""
    for team in Team:
        for machine in machine_names(team):
            assert graph.nodes[f"{machine}-I"].properties["side"] == "input"
            assert graph.nodes[f"{machine}-O"].properties == {
                **graph.nodes[f"{machine}-O"].properties,
                "mps": machine,
                "side": "output",
            }
        entry = f"{team.prefix}-ins-in"
        assert graph.nodes[entry].properties == {"entry": str(team)}
        for number, spot in enumerate(START_SPOTS[team], start=1):
            name = f"{team.prefix}-ins-{number}"
            assert graph.position(name) == spot
            assert [n for n, _ in graph.neighbours(name)] == [entry]
    assert all(name.startswith("WP-") for name in graph.nodes if not graph.nodes[name].properties)
    assert len(graph) == len(graph.nodes) and "C-BS-I" in graph


def test_side_nodes_at_machine_sides(
    games: dict[int, tuple[dict[str, MachinePlacement], NavGraph]],
) -> None:
    """Rules §2.9 / [SIM] §2.8: a machine side node is where a robot stands at that side."""
    placement, graph = games[3]
    for name, machine in placement.items():
        assert graph.position(f"{name}-I") == machine.input_point
        assert graph.position(f"{name}-O") == machine.output_point


def test_clearance_check_itself() -> None:
    """The check used below (rules §2.9 footprint 0.35 × 0.7 m) sees crossings and near misses."""
    m = MachinePlacement("C-RS1", Team.CYAN, MachineType.RS, 6, 3.0, 2.25, math.pi / 4)
    assert segment_clearance((2.0, 2.25), (4.0, 2.25), m) == 0.0
    assert segment_clearance((3.0, 2.25), (3.0, 2.25), m) == 0.0
    x, y = m.input_point
    assert segment_clearance((x, y), (x, y), m) == pytest.approx(0.6 - 0.175)
    assert segment_clearance((2.0, 2.75), (3.5, 2.75), m) < ROBOT_RADIUS
    assert segment_clearance((2.0, 1.0), (4.0, 1.0), m) > ROBOT_RADIUS


def test_connected_for_every_placement(
    games: dict[int, tuple[dict[str, MachinePlacement], NavGraph]],
) -> None:
    """docs/protocol.md / rules §2.6: every node reachable from every other, for any placement."""
    for seed, (_, graph) in games.items():
        assert reachable(graph, "C-ins-1") == set(graph.nodes), seed
        # and without passing through machine sides: via the (passable) entry node
        for name in graph.nodes:
            assert graph.cost("M-ins-in", name) < math.inf


def test_no_edge_touches_a_machine(
    games: dict[int, tuple[dict[str, MachinePlacement], NavGraph]],
) -> None:
    """edges are ways that can be travelled: no edge comes within ROBOT_RADIUS of a
    machine footprint (rules §2.9), i.e. crosses the footprint inflated by the robot radius."""
    for seed, (placement, graph) in games.items():
        for a, b, cost in graph.edges():
            pa, pb = graph.position(a), graph.position(b)
            assert cost == pytest.approx(math.dist(pa, pb))
            for machine in placement.values():
                assert segment_clearance(pa, pb, machine) >= ROBOT_RADIUS - 1e-6, (seed, a, b)


def test_nodes_inside_the_field(
    games: dict[int, tuple[dict[str, MachinePlacement], NavGraph]],
) -> None:
    """Rules §2.2/§2.3: all nodes but the start spots lie inside the walls, with a robot's
    clearance; so all edges but the start edges do too (the field is convex)."""
    for _, graph in games.values():
        for node in graph.nodes.values():
            if "start" in node.properties:
                assert not inside_field(node.x, node.y)
            else:
                assert inside_field(node.x, node.y, WALL_CLEARANCE - 1e-9), node


# --- search ---


def test_astar_matches_dijkstra(
    games: dict[int, tuple[dict[str, MachinePlacement], NavGraph]],
) -> None:
    """docs/protocol.md: A* with the straight-line heuristic finds shortest paths; cost in metres.
    Paths do not pass through machine sides or start spots."""
    for seed in (0, 1, 17, 99):
        _, graph = games[seed]
        names = [n for n in graph.nodes if not n.startswith("WP-")]
        for start in names:
            reference = dijkstra(graph, start)
            for goal in names:
                path = graph.search_path(start, goal)
                assert path.nodes[0] == start and path.nodes[-1] == goal
                assert all(passable(graph, n) for n in path.nodes[1:-1]), path
                assert path.cost == pytest.approx(reference[goal], abs=1e-9)
                assert path_length(graph, path) == pytest.approx(path.cost)
                assert graph.cost(start, goal) == pytest.approx(reference[goal], abs=1e-9)


def test_cost_stopped_at_the_goal_is_the_full_searchs(
    games: dict[int, tuple[dict[str, MachinePlacement], NavGraph]],
) -> None:
    """`cost` stops its search at the goal (a drive's legs are neighbours): the
    number is bit for bit the one a search of the whole graph gives, so games
    do not change."""
    for seed in (0, 3, 42):
        _, graph = games[seed]
        fresh = NavGraph(graph.nodes.values(), graph.edges(), graph.machines)
        for start in graph.nodes:
            whole = dict(fresh._dijkstra(start))
            for goal in graph.nodes:
                assert fresh.cost(start, goal) == whole[goal]


def test_path_to_itself(graph: NavGraph) -> None:
    """search_path: a path from a node to itself has one node and cost 0."""
    assert graph.search_path("C-BS-O", "C-BS-O") == Path(("C-BS-O",), 0.0)


def test_search_path_from_pose(
    games: dict[int, tuple[dict[str, MachinePlacement], NavGraph]],
) -> None:
    """search_path from an arbitrary pose; the first segment is free and counted."""
    placement, graph = games[5]
    goal = "M-CS2-I"
    # at a node: the same as searching from that node
    x, y = graph.position("C-RS1-O")
    assert graph.search_path_from_pose(x, y, goal) == graph.search_path("C-RS1-O", goal)
    # in the insertion area: starts at the nearest start spot
    path = graph.search_path_from_pose(4.4, -0.6, goal)
    assert path.nodes[0] == "C-ins-2"
    assert path.cost == pytest.approx(
        math.dist((4.4, -0.6), (4.5, -0.5)) + graph.cost("C-ins-2", goal)
    )
    # anywhere free in the field: a free first segment to a non-start node
    rng = random.Random(2)
    for _ in range(50):
        x, y = rng.uniform(-5.5, 5.5), rng.uniform(0.5, 5.5)
        if any(segment_clearance((x, y), (x, y), m) < ROBOT_RADIUS for m in placement.values()):
            continue
        path = graph.search_path_from_pose(x, y, goal)
        first = graph.position(path.nodes[0])
        assert "start" not in graph.nodes[path.nodes[0]].properties
        assert all(
            segment_clearance((x, y), first, m) >= ROBOT_RADIUS - 1e-6 for m in placement.values()
        )
        assert path.cost == pytest.approx(
            math.dist((x, y), first) + graph.cost(path.nodes[0], goal)
        )


def test_search_path_from_inside_a_machine_falls_back(
    games: dict[int, tuple[dict[str, MachinePlacement], NavGraph]], caplog: pytest.LogCaptureFixture
) -> None:
    """docs/protocol.md: a pose with no free segment still gets a path, from its nearest node."""
    placement, graph = games[5]
    machine = placement["C-CS1"]
    path = graph.search_path_from_pose(machine.x, machine.y, "C-BS-I")
    assert path.nodes[0] == graph.nearest_node(machine.x, machine.y)
    assert "no free segment" in caplog.text


def test_pairwise_costs(graph: NavGraph) -> None:
    """get_pairwise_costs: all ordered pairs of distinct nodes, symmetric costs."""
    names = [f"{m}-{s}" for m in machine_names(Team.CYAN) for s in "IO"] + ["C-ins-in", "C-ins-1"]
    costs = graph.pairwise_costs([*names, "C-BS-I"])
    assert len(costs) == len(names) * (len(names) - 1)
    table = {(a, b): c for a, b, c in costs}
    assert len(table) == len(costs)
    for (a, b), c in table.items():
        assert a != b and c > 0
        assert table[(b, a)] == pytest.approx(c)
        assert graph.cost(a, b) == c


def test_unknown_node(graph: NavGraph) -> None:
    """The services report an error for an unknown node; we name it and suggest."""
    with pytest.raises(NavGraphError, match=r"unknown navgraph node 'C-BS-X'.*C-BS-I") as err:
        graph.search_path("C-BS-X", "C-DS-I")
    assert isinstance(err.value, ValueError)
    with pytest.raises(NavGraphError, match="nowhere"):
        graph.cost("C-DS-I", "nowhere")
    with pytest.raises(NavGraphError):
        graph.pairwise_costs(["C-DS-I", "C-RS9-I"])
    with pytest.raises(NavGraphError):
        graph.search_path_from_pose(0.0, 3.0, "WP-0")


def test_no_path() -> None:
    """docs/protocol.md: no path between two nodes is an error, not an exception of another kind."""
    from sim_ctrl.sim.navgraph import Node

    graph = NavGraph([Node("a", 0, 0), Node("b", 1, 0), Node("c", 5, 5)], [("a", "b", 1.0)])
    assert graph.search_path("a", "b").cost == 1.0
    with pytest.raises(NavGraphError, match="no path"):
        graph.search_path("a", "c")
    with pytest.raises(NavGraphError, match="no path"):
        graph.cost("c", "a")


# --- wire form ---


def test_to_dict_round_trip(games: dict[int, tuple[dict[str, MachinePlacement], NavGraph]]) -> None:
    """navgraph topic: the full graph travels to agents (as JSON) and rebuilds."""
    _, graph = games[11]
    data = graph.to_dict()
    text = json.dumps(data)
    assert json.dumps(graph.to_dict()) == text  # deterministic
    rebuilt = NavGraph.from_dict(json.loads(text))
    assert rebuilt.to_dict() == data
    assert [n["name"] for n in data["nodes"]] == list(graph.nodes)
    assert len(data["edges"]) == len(graph.edges())
    for a, b, cost in data["edges"]:
        assert round(cost, 3) == cost
        assert list(graph.nodes).index(a) < list(graph.nodes).index(b)
    for a, b in (("C-BS-O", "M-DS-I"), ("C-ins-1", "C-CS2-O")):
        assert rebuilt.cost(a, b) == pytest.approx(graph.cost(a, b), abs=0.05)
    assert rebuilt.search_path_from_pose(4.4, -0.6, "C-DS-I").nodes[0] == "C-ins-2"
