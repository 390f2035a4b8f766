"""The navigation graph robots drive on (docs/protocol.md).

Nodes are points of interest (one per machine side, each team's field entry
and start spots) and travel waypoints on the lanes between the zones; edges
are straight segments that keep a robot of ROBOT_RADIUS clear of every machine
and cost their length in metres. Paths are searched with A* and a
straight-line heuristic, as rc11-sim-ctrl's `search_path` service does;
`pairwise_costs` is its `get_pairwise_costs`.

The simulator's `Game` builds one graph per game from `field.place_machines`;
robots use it for travel distances (hence travel times); agents receive
`to_dict()` in their hello message and may rebuild it with `from_dict`.

Which nodes and edges a game gets, and their names (stable across games, so
"WP-17" is always the same point), is described and generated in
`navlayout`; the clearance tests are in `geometry`. Both are re-exported
here where they are public (`Node`, `side_node`, ...).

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
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from sim_ctrl.sim.field import ROBOT_RADIUS, MachinePlacement, inside_field
from sim_ctrl.sim.geometry import Obstacle, segment_blocked
from sim_ctrl.sim.navlayout import (
    ENTRY_X,
    SIDE_LINKS,
    WALL_LANE,
    Node,
    build_layout,
    entry_node,
    side_node,
    start_node,
)

__all__ = [
    "ENTRY_X",
    "ROBOT_RADIUS",
    "SIDE_LINKS",
    "WALL_LANE",
    "NavGraph",
    "NavGraphError",
    "Node",
    "Path",
    "entry_node",
    "side_node",
    "start_node",
]

logger = logging.getLogger(__name__)

_ROUND = 3
_TERMINAL_KEYS = frozenset({"mps", "start"})


class NavGraphError(ValueError):
    """An unknown node name, or no path between two nodes."""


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
        self._paths: dict[tuple[str, str], Path] = {}
        """search_path's answers: robots drive the same few routes all game."""
        for a, b, cost in edges:
            self._check(a)
            self._check(b)
            if a == b:
                continue
            self._adj[a][b] = float(cost)
            self._adj[b][a] = float(cost)
        self.machines: tuple[MachinePlacement, ...] = tuple(machines)
        self._obstacles = [Obstacle.of(m) for m in self.machines]
        self._order = {name: i for i, name in enumerate(self.nodes)}
        self._dist: dict[str, dict[str, float]] = {}
        """Every node's cost from a source (pairwise_costs)."""
        self._pair: dict[tuple[str, str], float] = {}
        """`cost`'s answers."""
        # Paths may start or end at a machine side or a start spot but never pass
        # through one: a robot docked there would be in the way.
        self._terminal = frozenset(
            name for name, node in self.nodes.items() if _TERMINAL_KEYS & node.properties.keys()
        )

    # --- construction ---

    @classmethod
    def build(cls, placements: Mapping[str, MachinePlacement]) -> NavGraph:
        """Generate the graph for one machine placement (see `navlayout`).

        Args:
            placements: All machines of the game, as `field.place_machines`
                returns them.

        Returns:
            A connected graph: every node reachable from every other.
        """
        nodes, edges = build_layout(placements)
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
        """The shortest path between two nodes (A*, straight-line heuristic; docs/protocol.md).

        Machine sides and start spots may be the start or the goal but are never
        passed through.

        Raises:
            NavGraphError: For an unknown node or when no path exists.
        """
        known = self._paths.get((start, goal))
        if known is not None:
            return known  # the graph never changes, and the search is deterministic
        path = self._a_star(start, goal)
        self._paths[(start, goal)] = path
        return path

    def _a_star(self, start: str, goal: str) -> Path:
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
        """The shortest path from an arbitrary position to a node (docs/protocol.md).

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
            (n for n in candidates if not segment_blocked(x, y, n.x, n.y, self._obstacles)),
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
        """Shortest path cost between two nodes, metres (remembered).

        Raises:
            NavGraphError: For an unknown node or when no path exists.
        """
        known = self._pair.get((a, b))
        if known is not None:
            return known
        self._check(a)
        self._check(b)
        dist = self._dist.get(a)
        # A robot's drive asks for the cost of each leg of its path, mostly between
        # neighbours: a search stopped at `b` is far cheaper than all of `a`'s and
        # gives the very same number (Dijkstra's order up to `b` does not change).
        cost = dist.get(b) if dist is not None else self._dijkstra(a, b).get(b)
        if cost is None:
            raise NavGraphError(f"no path from {a!r} to {b!r}")
        self._pair[(a, b)] = cost
        return cost

    def pairwise_costs(self, names: Sequence[str]) -> list[tuple[str, str, float]]:
        """Costs between all ordered pairs of distinct nodes (get_pairwise_costs).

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
        for name in unique:
            if name not in self._dist:
                self._dist[name] = self._dijkstra(name)
        return [(a, b, self.cost(a, b)) for a in unique for b in unique if a != b]

    # --- helpers ---

    def _check(self, name: str) -> Node:
        node = self.nodes.get(name)
        if node is None:
            close = difflib.get_close_matches(name, list(self.nodes), n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise NavGraphError(f"unknown navgraph node {name!r}{hint}")
        return node

    def _dijkstra(self, source: str, target: str | None = None) -> dict[str, float]:
        """Shortest path costs from `source`; final for every node once `target`
        (if given) is reached, where the search stops."""
        dist: dict[str, float] = {source: 0.0}
        tie = itertools.count()
        frontier: list[tuple[float, int, str]] = [(0.0, next(tie), source)]
        done: set[str] = set()
        while frontier:
            d, _, current = heapq.heappop(frontier)
            if current in done:
                continue
            if current == target:
                break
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
