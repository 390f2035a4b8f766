"""The navigation graph robots drive on (seed §7.2).

Nodes are points of interest (one per machine side, each team's field entry
and start spots) and travel waypoints on the lanes between the zones; edges
are straight segments that keep a robot of ROBOT_RADIUS clear of every machine
and cost their length in metres. Paths are searched with A* and a
straight-line heuristic, as the seed's `search_path` service does;
`pairwise_costs` is its `get_pairwise_costs`.

The simulator's `Game` builds one graph per game from `field.place_machines`;
robots use it for travel distances (hence travel times); agents receive
`to_dict()` in their hello message and may rebuild it with `from_dict`.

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

Machine sides and start spots are path ends only: a path never passes through
one (a robot docked there would be in the way), so shortest paths run on the
waypoints and entry nodes.
"""

from __future__ import annotations

import difflib
import heapq
import itertools
import logging
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from sim_ctrl.protocol.vocabulary import Team
from sim_ctrl.sim.field import (
    FIELD_X_MAX,
    FIELD_Y_MAX,
    FIELD_Y_MIN,
    MACHINE_DEPTH,
    MACHINE_WIDTH,
    ROBOT_RADIUS,
    START_SPOTS,
    ZONE_HEIGHT,
    ZONE_WIDTH,
    MachinePlacement,
    inside_field,
)

__all__ = [
    "ROBOT_RADIUS",
    "NavGraph",
    "NavGraphError",
    "Node",
    "Path",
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

_ROUND = 3
_TERMINAL_KEYS = frozenset({"mps", "start"})
_EPS = 1e-9


class NavGraphError(ValueError):
    """An unknown node name, or no path between two nodes."""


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


@dataclass(frozen=True)
class Path:
    """A path through the graph.

    Attributes:
        nodes: Node names from start to goal, both included (a tuple, so the
            path is immutable).
        cost: Length in metres.
    """

    nodes: tuple[str, ...]
    cost: float


# --- geometry -------------------------------------------------------------


@dataclass(frozen=True)
class _Obstacle:
    """A machine footprint in its own frame, with the bounding box of its inflation."""

    cx: float
    cy: float
    cos: float
    sin: float
    half_depth: float
    half_width: float
    bbox: tuple[float, float, float, float]

    @classmethod
    def of(cls, machine: MachinePlacement) -> _Obstacle:
        c, s = math.cos(machine.yaw), math.sin(machine.yaw)
        a, b = MACHINE_DEPTH / 2.0, MACHINE_WIDTH / 2.0
        ex = abs(c) * a + abs(s) * b + ROBOT_RADIUS
        ey = abs(s) * a + abs(c) * b + ROBOT_RADIUS
        bbox = (machine.x - ex, machine.y - ey, machine.x + ex, machine.y + ey)
        return cls(machine.x, machine.y, c, s, a, b, bbox)

    def local(self, x: float, y: float) -> tuple[float, float]:
        dx, dy = x - self.cx, y - self.cy
        return (dx * self.cos + dy * self.sin, -dx * self.sin + dy * self.cos)


def _point_box_distance(u: float, v: float, a: float, b: float) -> float:
    du = max(abs(u) - a, 0.0)
    dv = max(abs(v) - b, 0.0)
    return math.hypot(du, dv)


def _point_segment_distance(
    px: float, py: float, ax: float, ay: float, bx: float, by: float
) -> float:
    dx, dy = bx - ax, by - ay
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 == 0.0 else max(0.0, min(1.0, ((px - ax) * dx + (py - ay) * dy) / length2))
    return math.hypot(px - ax - t * dx, py - ay - t * dy)


def _segment_crosses_box(au: float, av: float, bu: float, bv: float, a: float, b: float) -> bool:
    """Liang–Barsky: does the segment meet the box [-a, a] × [-b, b]?"""
    t0, t1 = 0.0, 1.0
    du, dv = bu - au, bv - av
    for p, q in ((-du, au + a), (du, a - au), (-dv, av + b), (dv, b - av)):
        if p == 0.0:
            if q < 0.0:
                return False
            continue
        t = q / p
        if p < 0.0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
        if t0 > t1:
            return False
    return True


def _segment_blocked(
    ax: float, ay: float, bx: float, by: float, obstacles: Sequence[_Obstacle]
) -> bool:
    """Whether a robot driving from a to b would touch a machine.

    That is whether the segment comes closer than ROBOT_RADIUS to some
    footprint (it meets the footprint inflated by a disc of that radius).
    """
    lo_x, hi_x = min(ax, bx), max(ax, bx)
    lo_y, hi_y = min(ay, by), max(ay, by)
    limit = ROBOT_RADIUS - _EPS
    for ob in obstacles:
        x0, y0, x1, y1 = ob.bbox
        if hi_x <= x0 or lo_x >= x1 or hi_y <= y0 or lo_y >= y1:
            continue
        au, av = ob.local(ax, ay)
        bu, bv = ob.local(bx, by)
        a, b = ob.half_depth, ob.half_width
        if _segment_crosses_box(au, av, bu, bv, a, b):
            return True
        if _point_box_distance(au, av, a, b) < limit or _point_box_distance(bu, bv, a, b) < limit:
            return True
        for cu, cv in ((a, b), (-a, b), (-a, -b), (a, -b)):
            if _point_segment_distance(cu, cv, au, av, bu, bv) < limit:
                return True
    return False


def _point_blocked(x: float, y: float, obstacles: Sequence[_Obstacle]) -> bool:
    for ob in obstacles:
        x0, y0, x1, y1 = ob.bbox
        if x0 < x < x1 and y0 < y < y1:
            u, v = ob.local(x, y)
            if _point_box_distance(u, v, ob.half_depth, ob.half_width) < ROBOT_RADIUS - _EPS:
                return True
    return False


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


# --- the graph ------------------------------------------------------------


def _fmt(value: float) -> float:
    out = round(value, _ROUND)
    return 0.0 if out == 0.0 else out  # no "-0.0" in the JSON


class NavGraph:
    """An undirected graph of named nodes with Euclidean edge costs.

    Build one per game with `NavGraph.build(placements)`, or rebuild a
    received one with `NavGraph.from_dict`. All queries are read-only; costs
    are cached per source node.

    Attributes:
        nodes: Node by name, in a fixed order (machine sides, entry and start
            nodes, then waypoints).
    """

    def __init__(
        self,
        nodes: Iterable[Node],
        edges: Iterable[tuple[str, str, float]],
        machines: Iterable[MachinePlacement] = (),
    ) -> None:
        """Create a graph from nodes and edges.

        Args:
            nodes: The nodes; names must be unique.
            edges: (a, b, cost) triples, undirected; a repeated edge keeps the
                last cost.
            machines: The machines the graph avoids; used by
                `search_path_from_pose` to find a free first segment.

        Raises:
            NavGraphError: For a duplicate node name or an edge naming an
                unknown node.
        """
        self.nodes: dict[str, Node] = {}
        for node in nodes:
            if node.name in self.nodes:
                raise NavGraphError(f"duplicate navgraph node {node.name!r}")
            self.nodes[node.name] = node
        self._adj: dict[str, dict[str, float]] = {name: {} for name in self.nodes}
        for a, b, cost in edges:
            self._check(a)
            self._check(b)
            if a == b:
                continue
            self._adj[a][b] = float(cost)
            self._adj[b][a] = float(cost)
        self.machines: tuple[MachinePlacement, ...] = tuple(machines)
        self._obstacles = [_Obstacle.of(m) for m in self.machines]
        self._order = {name: i for i, name in enumerate(self.nodes)}
        self._dist: dict[str, dict[str, float]] = {}
        # Paths may start or end at a machine side or a start spot but never pass
        # through one: a robot docked there would be in the way.
        self._terminal = frozenset(
            name for name, node in self.nodes.items() if _TERMINAL_KEYS & node.properties.keys()
        )

    # --- construction ---

    @classmethod
    def build(cls, placements: Mapping[str, MachinePlacement]) -> NavGraph:
        """Generate the graph for one machine placement.

        Args:
            placements: All machines of the game, as `field.place_machines`
                returns them.

        Returns:
            A connected graph: every node reachable from every other.
        """
        obstacles = [_Obstacle.of(m) for m in placements.values()]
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
            elif _point_blocked(x, y, obstacles):
                logger.debug("navgraph: waypoint %s at (%.2f, %.2f) is covered", name, x, y)
            else:
                grid[name] = Node(name, x, y, {})
        grid_adj: dict[str, list[str]] = {name: [] for name in grid}
        for a_name, b_name in _GRID_EDGES:
            a, b = grid.get(a_name), grid.get(b_name)
            if a is None or b is None or _segment_blocked(a.x, a.y, b.x, b.y, obstacles):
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
                if _segment_blocked(x, y, gate.x, gate.y, obstacles):  # pragma: no cover
                    logger.warning("navgraph: %s -> %s passes a machine", start.name, gate.name)
                starts.append(start)
                link(start, gate)

        entries = [grid[name] for name in entry_names]
        waypoints = [node for node in lanes if node.name not in entry_names]
        nodes = sides + entries + starts + waypoints
        return cls(nodes, edges, placements.values())

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> NavGraph:
        """Rebuild a graph from `to_dict()` output.

        Raises:
            NavGraphError: For an edge naming an unknown node.
            KeyError: For a missing "nodes" or "edges" key.
        """
        nodes = [
            Node(str(n["name"]), float(n["x"]), float(n["y"]), dict(n.get("properties", {})))
            for n in data["nodes"]
        ]
        edges = [(str(a), str(b), float(c)) for a, b, c in data["edges"]]
        machines = [MachinePlacement.from_dict(m) for m in data.get("machines", [])]
        return cls(nodes, edges, machines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form, numbers rounded to millimetres.

        Returns:
            {"nodes": [{"name", "x", "y", "properties"}, ...] in node order,
            "edges": [[a, b, cost], ...] with a before b in node order, sorted,
            "machines": [MachinePlacement.to_dict(), ...]}.
        """
        return {
            "nodes": [
                {"name": n.name, "x": _fmt(n.x), "y": _fmt(n.y), "properties": dict(n.properties)}
                for n in self.nodes.values()
            ],
            "edges": [[a, b, _fmt(cost)] for a, b, cost in self.edges()],
            "machines": [m.to_dict() for m in self.machines],
        }

    # --- queries ---

    def edges(self) -> list[tuple[str, str, float]]:
        """Every edge once, as (a, b, cost) with a before b in node order, sorted."""
        order = self._order
        out = [
            (a, b, cost)
            for a, neighbours in self._adj.items()
            for b, cost in neighbours.items()
            if order[a] < order[b]
        ]
        out.sort(key=lambda e: (order[e[0]], order[e[1]]))
        return out

    def neighbours(self, name: str) -> list[tuple[str, float]]:
        """The nodes one edge away, with the edge cost, in node order.

        Raises:
            NavGraphError: For an unknown node.
        """
        self._check(name)
        return sorted(self._adj[name].items(), key=lambda item: self._order[item[0]])

    def position(self, name: str) -> tuple[float, float]:
        """(x, y) of a node.

        Raises:
            NavGraphError: For an unknown node.
        """
        node = self._check(name)
        return (node.x, node.y)

    def nearest_node(self, x: float, y: float) -> str:
        """The node closest to a point (straight-line distance; first in node order on ties)."""
        if not self.nodes:
            raise NavGraphError("the navgraph has no nodes")
        return min(self.nodes.values(), key=lambda n: math.hypot(n.x - x, n.y - y)).name

    def search_path(self, start: str, goal: str) -> Path:
        """The shortest path between two nodes (A*, straight-line heuristic; seed §7.2.2).

        Machine sides and start spots may be the start or the goal but are never
        passed through.

        Raises:
            NavGraphError: For an unknown node or when no path exists.
        """
        self._check(start)
        goal_node = self._check(goal)
        gx, gy = goal_node.x, goal_node.y

        def h(name: str) -> float:
            node = self.nodes[name]
            return math.hypot(node.x - gx, node.y - gy)

        best: dict[str, float] = {start: 0.0}
        parent: dict[str, str] = {}
        closed: set[str] = set()
        tie = itertools.count()
        frontier: list[tuple[float, int, str]] = [(h(start), next(tie), start)]
        while frontier:
            _, _, current = heapq.heappop(frontier)
            if current in closed:
                continue
            if current == goal:
                path = [goal]
                while path[-1] != start:
                    path.append(parent[path[-1]])
                return Path(tuple(reversed(path)), best[goal])
            closed.add(current)
            if current in self._terminal and current != start:
                continue
            g = best[current]
            for nxt, cost in self._adj[current].items():
                candidate = g + cost
                if candidate < best.get(nxt, math.inf) - 1e-12:
                    best[nxt] = candidate
                    parent[nxt] = current
                    closed.discard(nxt)
                    heapq.heappush(frontier, (candidate + h(nxt), next(tie), nxt))
        raise NavGraphError(f"no path from {start!r} to {goal!r}")

    def search_path_from_pose(self, x: float, y: float, goal: str) -> Path:
        """The shortest path from an arbitrary position to a node (seed §7.2.2).

        The path starts at the nearest node that a straight segment from (x, y)
        reaches without touching a machine (start nodes only count for a
        position outside the field). If none does, for instance because the
        position is inside a machine, the nearest node is used and a warning
        is logged.

        Returns:
            The path from that node (the position itself is not in
            `Path.nodes`); its cost includes the first segment.

        Raises:
            NavGraphError: For an unknown goal or when no path exists.
        """
        self._check(goal)
        in_field = inside_field(x, y)
        candidates = sorted(
            (node for node in self.nodes.values() if not (in_field and "start" in node.properties)),
            key=lambda n: (math.hypot(n.x - x, n.y - y), self._order[n.name]),
        )
        first = next(
            (n for n in candidates if not _segment_blocked(x, y, n.x, n.y, self._obstacles)),
            None,
        )
        if first is None:
            if not candidates:
                raise NavGraphError("the navgraph has no nodes")
            first = candidates[0]
            logger.warning(
                "navgraph: no free segment from (%.2f, %.2f); starting at %s", x, y, first.name
            )
        path = self.search_path(first.name, goal)
        return Path(path.nodes, path.cost + math.hypot(first.x - x, first.y - y))

    def cost(self, a: str, b: str) -> float:
        """Shortest path cost between two nodes, metres (cached per source node).

        Raises:
            NavGraphError: For an unknown node or when no path exists.
        """
        self._check(a)
        self._check(b)
        dist = self._dist.get(a)
        if dist is None:
            dist = self._dist[a] = self._dijkstra(a)
        if b not in dist:
            raise NavGraphError(f"no path from {a!r} to {b!r}")
        return dist[b]

    def pairwise_costs(self, names: Sequence[str]) -> list[tuple[str, str, float]]:
        """Costs between all ordered pairs of distinct nodes (seed §7.2.2 get_pairwise_costs).

        Args:
            names: Node names; repeated names count once.

        Returns:
            (a, b, cost) for every a != b, in the order of `names`:
            n · (n - 1) entries for n distinct names.

        Raises:
            NavGraphError: For an unknown node or when some pair has no path.
        """
        unique = list(dict.fromkeys(names))
        for name in unique:
            self._check(name)
        return [(a, b, self.cost(a, b)) for a in unique for b in unique if a != b]

    # --- helpers ---

    def _check(self, name: str) -> Node:
        node = self.nodes.get(name)
        if node is None:
            close = difflib.get_close_matches(name, list(self.nodes), n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise NavGraphError(f"unknown navgraph node {name!r}{hint}")
        return node

    def _dijkstra(self, source: str) -> dict[str, float]:
        dist: dict[str, float] = {source: 0.0}
        tie = itertools.count()
        frontier: list[tuple[float, int, str]] = [(0.0, next(tie), source)]
        done: set[str] = set()
        while frontier:
            d, _, current = heapq.heappop(frontier)
            if current in done:
                continue
            done.add(current)
            if current in self._terminal and current != source:
                continue
            for nxt, cost in self._adj[current].items():
                candidate = d + cost
                if candidate < dist.get(nxt, math.inf):
                    dist[nxt] = candidate
                    heapq.heappush(frontier, (candidate, next(tie), nxt))
        return dist

    def __len__(self) -> int:
        return len(self.nodes)

    def __contains__(self, name: object) -> bool:
        return name in self.nodes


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
    obstacles: Sequence[_Obstacle],
    link: Callable[[Node, Node], None],
) -> None:
    """Link a machine side to its SIDE_LINKS nearest freely reachable lane nodes."""
    ranked = sorted(lanes, key=lambda n: math.hypot(n.x - node.x, n.y - node.y))
    found = 0
    for lane in ranked:
        if not _segment_blocked(node.x, node.y, lane.x, lane.y, obstacles):
            link(node, lane)
            found += 1
            if found == SIDE_LINKS:
                return
    if found == 0:  # pragma: no cover - the zone borders are always reachable
        logger.warning(
            "navgraph: no free segment from %s; linking it to %s anyway", node.name, ranked[0].name
        )
        link(node, ranked[0])
