"""The layout of the navigation graph: node names, the lane grid, and which edges a game gets.

Called by `NavGraph.build` (in `navgraph`), which turns what `build_layout`
returns into a graph; the graph's queries live there. Geometry (whether a
robot fits somewhere) comes from `geometry`.

Layout (names are stable across games, so "WP-17" is always the same point):

- `<machine>-I` / `<machine>-O` at the machine's input and output points;
- `C-ins-in` / `M-ins-in` at (±4.0, 0.4), inside the field on the x = ±4 lane
  right above the team's insertion area;
- `C-ins-1..3` / `M-ins-1..3` at the start spots outside the wall, each
  connected only to its team's entry node;
- `WP-<n>` on the zone borders x ∈ {0, ±2, ±4} (y = 0.4 … 5.6) and
  y ∈ {1.5, 3, 4.5} (x = -5.6 … 5.6), plus lanes WALL_LANE from the walls
  (x = ±5.6, y = 0.4, y = 5.6). The zone borders are always free (machines
  keep their inflated footprint inside their zone); segments along the wall
  lanes and zone diagonals are used where no machine is in the way.

Each machine side is linked to its SIDE_LINKS nearest lane nodes that a free
straight segment reaches; waypoints a machine covers, and waypoints cut off
from the entry nodes' lanes, are left out.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from sim_ctrl.protocol.vocabulary import Team
from sim_ctrl.sim.field import (
    FIELD_X_MAX,
    FIELD_Y_MAX,
    FIELD_Y_MIN,
    START_SPOTS,
    ZONE_HEIGHT,
    ZONE_WIDTH,
    MachinePlacement,
)
from sim_ctrl.sim.geometry import Obstacle, point_blocked, segment_blocked

__all__ = [
    "ENTRY_X",
    "SIDE_LINKS",
    "WALL_LANE",
    "Node",
    "build_layout",
    "entry_node",
    "side_node",
    "start_node",
]

logger = logging.getLogger(__name__)

WALL_LANE = 0.4
"""Distance of the outermost waypoints from the walls, metres: a robot of
ROBOT_RADIUS driving there keeps 0.2 m from the wall."""
SIDE_LINKS = 3
"""How many lane nodes (waypoints, entry nodes) each machine side is linked
to: the nearest ones reachable by a free straight segment."""
ENTRY_X = 4.0
"""|x| of the field entry nodes, metres: on the always-free x = ±4 lane,
above the middle of the insertion area (x ∈ [3, 6], rules §2.3)."""


def side_node(machine: str, side: str) -> str:
    """Node name of a machine side: ("C-BS", "input") -> "C-BS-I"."""
    return f"{machine}-{side[0].upper()}"


def entry_node(team: Team) -> str:
    """Node name of a team's field entry: "C-ins-in"."""
    return f"{team.prefix}-ins-in"


def start_node(team: Team, robot: int) -> str:
    """Node name of a robot's start spot: (CYAN, 1) -> "C-ins-1"."""
    return f"{team.prefix}-ins-{robot}"


@dataclass(frozen=True)
class Node:
    """A point of interest or travel node.

    Attributes:
        name: Unique node name.
        x: Position x, metres.
        y: Position y, metres.
        properties: Free key/value pairs, as in the Fawkes navgraph: machine
            sides carry "mps", "side" ("input"/"output") and "orientation"
            (the yaw a docked robot faces, radians in [-π, π]); entry and start nodes
            carry "entry" or "start" (the team) and start nodes "robot".
    """

    name: str
    x: float
    y: float
    properties: dict[str, str] = field(default_factory=dict)


# --- the fixed lane grid --------------------------------------------------


def _lane_grid() -> tuple[list[tuple[str, float, float]], list[tuple[str, str]]]:
    """Waypoint slots and candidate edges between them, the same for every game.

    Returns:
        (slots, candidate edges): slots are (name, x, y), the two slots at
        (±ENTRY_X, WALL_LANE) are the entry nodes; edges join consecutive
        slots along each lane and the corners of each zone diagonally.
    """
    x_out = FIELD_X_MAX - WALL_LANE
    y_low, y_high = FIELD_Y_MIN + WALL_LANE, FIELD_Y_MAX - WALL_LANE
    inner_x = [-4.0, -2.0, 0.0, 2.0, 4.0]  # vertical zone borders
    inner_y = [1.5, 3.0, 4.5]  # horizontal zone borders
    points: set[tuple[float, float]] = set()
    # vertical borders, from wall lane to wall lane, with midpoints between borders
    for x in inner_x:
        for y in (y_low, 0.95, 1.5, 2.25, 3.0, 3.75, 4.5, 5.05, y_high):
            points.add((x, y))
    # horizontal borders, across the field, with zone-edge midpoints
    for y in inner_y:
        for x in (-x_out, -5.0, -3.0, -1.0, 1.0, 3.0, 5.0, x_out):
            points.add((x, y))
    # wall-lane corners
    for x in (-x_out, x_out):
        for y in (y_low, y_high):
            points.add((x, y))

    entries = {
        (ENTRY_X, y_low): entry_node(Team.CYAN),
        (-ENTRY_X, y_low): entry_node(Team.MAGENTA),
    }
    slots: list[tuple[str, float, float]] = []
    name_at: dict[tuple[float, float], str] = {}
    number = 0
    for x, y in sorted(points):
        if (x, y) in entries:
            name = entries[(x, y)]
        else:
            number += 1
            name = f"WP-{number}"
        slots.append((name, x, y))
        name_at[(x, y)] = name

    edges: list[tuple[str, str]] = []
    by_x: dict[float, list[float]] = {}
    by_y: dict[float, list[float]] = {}
    for x, y in sorted(points):
        by_x.setdefault(x, []).append(y)
        by_y.setdefault(y, []).append(x)
    for x, ys in by_x.items():
        ys.sort()
        edges.extend((name_at[(x, y0)], name_at[(x, y1)]) for y0, y1 in itertools.pairwise(ys))
    for y, xs in by_y.items():
        xs.sort()
        edges.extend((name_at[(x0, y)], name_at[(x1, y)]) for x0, x1 in itertools.pairwise(xs))

    def lane_x(x: float) -> float:
        return max(-x_out, min(x_out, x))

    def lane_y(y: float) -> float:
        return max(y_low, min(y_high, y))

    for col in range(-3, 3):
        for row in range(4):
            x0, x1 = lane_x(col * ZONE_WIDTH), lane_x((col + 1) * ZONE_WIDTH)
            y0, y1 = lane_y(row * ZONE_HEIGHT), lane_y((row + 1) * ZONE_HEIGHT)
            edges.append((name_at[(x0, y0)], name_at[(x1, y1)]))
            edges.append((name_at[(x0, y1)], name_at[(x1, y0)]))
    return slots, edges


_GRID_SLOTS, _GRID_EDGES = _lane_grid()


def build_layout(
    placements: Mapping[str, MachinePlacement],
) -> tuple[list[Node], list[tuple[str, str, float]]]:
    """The nodes and edges of the graph for one machine placement.

    Args:
        placements: All machines of the game, as `field.place_machines`
            returns them.

    Returns:
        (nodes, edges): the nodes in graph order (machine sides, entry and
        start nodes, then waypoints) and (a, b, cost) edges, cost the
        straight-line length in metres; every node reachable from every other.
    """
    obstacles = [Obstacle.of(m) for m in placements.values()]
    edges: list[tuple[str, str, float]] = []

    def link(a: Node, b: Node) -> None:
        edges.append((a.name, b.name, math.hypot(a.x - b.x, a.y - b.y)))

    sides: list[Node] = []
    for machine in placements.values():
        for side, point, facing in (
            ("input", machine.input_point, machine.yaw + math.pi),
            ("output", machine.output_point, machine.yaw),
        ):
            props = {
                "mps": machine.name,
                "side": side,
                "orientation": f"{math.remainder(facing, 2 * math.pi):.3f}",
            }
            sides.append(Node(side_node(machine.name, side), point[0], point[1], props))

    # waypoints no machine covers (entry nodes are on free lanes), and free lane edges
    entry_names = {entry_node(team): team for team in Team}
    grid: dict[str, Node] = {}
    for name, x, y in _GRID_SLOTS:
        if name in entry_names:
            grid[name] = Node(name, x, y, {"entry": str(entry_names[name])})
        elif point_blocked(x, y, obstacles):
            logger.debug("navgraph: waypoint %s at (%.2f, %.2f) is covered", name, x, y)
        else:
            grid[name] = Node(name, x, y, {})
    grid_adj: dict[str, list[str]] = {name: [] for name in grid}
    for a_name, b_name in _GRID_EDGES:
        a, b = grid.get(a_name), grid.get(b_name)
        if a is None or b is None or segment_blocked(a.x, a.y, b.x, b.y, obstacles):
            continue
        link(a, b)
        grid_adj[a_name].append(b_name)
        grid_adj[b_name].append(a_name)

    # keep the lane network the entry nodes are on; drop cut-off waypoints
    core = _component(grid_adj, entry_node(Team.CYAN))
    for entry in entry_names:
        if entry not in core:  # pragma: no cover - the x = ±4 lanes are always free
            logger.warning("navgraph: %s is cut off from the lanes", entry)
            core |= _component(grid_adj, entry)
    if len(core) < len(grid):
        dropped = [name for name in grid if name not in core]
        logger.debug("navgraph: dropping cut-off waypoints %s", ", ".join(dropped))
        edges = [e for e in edges if e[0] in core and e[1] in core]
    lanes = [node for name, node in grid.items() if name in core]

    for node in sides:
        _link_to_lanes(node, lanes, obstacles, link)

    starts: list[Node] = []
    for team in Team:
        gate = grid[entry_node(team)]
        for number, (x, y) in enumerate(START_SPOTS[team], start=1):
            props = {"start": str(team), "robot": str(number)}
            start = Node(start_node(team, number), x, y, props)
            if segment_blocked(x, y, gate.x, gate.y, obstacles):  # pragma: no cover
                logger.warning("navgraph: %s -> %s passes a machine", start.name, gate.name)
            starts.append(start)
            link(start, gate)

    entries = [grid[name] for name in entry_names]
    waypoints = [node for node in lanes if node.name not in entry_names]
    nodes = sides + entries + starts + waypoints
    return nodes, edges


def _component(adj: Mapping[str, list[str]], start: str) -> set[str]:
    seen = {start}
    stack = [start]
    while stack:
        for nxt in adj[stack.pop()]:
            if nxt not in seen:
                seen.add(nxt)
                stack.append(nxt)
    return seen


def _link_to_lanes(
    node: Node,
    lanes: Sequence[Node],
    obstacles: Sequence[Obstacle],
    link: Callable[[Node, Node], None],
) -> None:
    """Link a machine side to its SIDE_LINKS nearest freely reachable lane nodes."""
    ranked = sorted(lanes, key=lambda n: math.hypot(n.x - node.x, n.y - node.y))
    found = 0
    for lane in ranked:
        if not segment_blocked(node.x, node.y, lane.x, lane.y, obstacles):
            link(node, lane)
            found += 1
            if found == SIDE_LINKS:
                return
    if found == 0:  # pragma: no cover - the zone borders are always reachable
        logger.warning(
            "navgraph: no free segment from %s; linking it to %s anyway", node.name, ranked[0].name
        )
        link(node, ranked[0])
