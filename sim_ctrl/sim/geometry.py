"""Clearance geometry of the navigation graph: can a robot drive here without touching a machine?

A machine footprint (`Obstacle`, a MACHINE_DEPTH × MACHINE_WIDTH box turned by
the machine's yaw) and the tests the graph is built with: whether a point
(`point_blocked`) or a straight segment (`segment_blocked`) comes closer
than ROBOT_RADIUS to some footprint, i.e. meets the footprint inflated by a
disc of that radius. Pure functions of `field.MachinePlacement`; no state.

Called by `navlayout` (which waypoints and edges `NavGraph.build` keeps)
and `navgraph` (`NavGraph.search_path_from_pose` looks for a free first
segment).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from sim_ctrl.sim.field import MACHINE_DEPTH, MACHINE_WIDTH, ROBOT_RADIUS, MachinePlacement

__all__ = [
    "Obstacle",
    "point_blocked",
    "point_box_distance",
    "point_segment_distance",
    "segment_blocked",
    "segment_crosses_box",
]

_EPS = 1e-9


@dataclass(frozen=True)
class Obstacle:
    """A machine footprint in its own frame, with the bounding box of its inflation."""

    cx: float
    cy: float
    cos: float
    sin: float
    half_depth: float
    half_width: float
    bbox: tuple[float, float, float, float]

    @classmethod
    def of(cls, machine: MachinePlacement) -> Obstacle:
        """The footprint of a placed machine."""
        c, s = math.cos(machine.yaw), math.sin(machine.yaw)
        a, b = MACHINE_DEPTH / 2.0, MACHINE_WIDTH / 2.0
        ex = abs(c) * a + abs(s) * b + ROBOT_RADIUS
        ey = abs(s) * a + abs(c) * b + ROBOT_RADIUS
        bbox = (machine.x - ex, machine.y - ey, machine.x + ex, machine.y + ey)
        return cls(machine.x, machine.y, c, s, a, b, bbox)

    def local(self, x: float, y: float) -> tuple[float, float]:
        """A field point in the machine's frame (u along its depth, v along its width)."""
        dx, dy = x - self.cx, y - self.cy
        return (dx * self.cos + dy * self.sin, -dx * self.sin + dy * self.cos)


def point_box_distance(u: float, v: float, a: float, b: float) -> float:
    """Distance from (u, v) to the box [-a, a] × [-b, b] (0 inside it)."""
    du = max(abs(u) - a, 0.0)
    dv = max(abs(v) - b, 0.0)
    return math.hypot(du, dv)


def point_segment_distance(
    px: float, py: float, ax: float, ay: float, bx: float, by: float
) -> float:
    """Distance from point p to the segment from a to b."""
    dx, dy = bx - ax, by - ay
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 == 0.0 else max(0.0, min(1.0, ((px - ax) * dx + (py - ay) * dy) / length2))
    return math.hypot(px - ax - t * dx, py - ay - t * dy)


def segment_crosses_box(au: float, av: float, bu: float, bv: float, a: float, b: float) -> bool:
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


def segment_blocked(
    ax: float, ay: float, bx: float, by: float, obstacles: Sequence[Obstacle]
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
        if segment_crosses_box(au, av, bu, bv, a, b):
            return True
        if point_box_distance(au, av, a, b) < limit or point_box_distance(bu, bv, a, b) < limit:
            return True
        for cu, cv in ((a, b), (-a, b), (-a, -b), (a, -b)):
            if point_segment_distance(cu, cv, au, av, bu, bv) < limit:
                return True
    return False


def point_blocked(x: float, y: float, obstacles: Sequence[Obstacle]) -> bool:
    """Whether a robot standing at (x, y) would touch a machine."""
    for ob in obstacles:
        x0, y0, x1, y1 = ob.bbox
        if x0 < x < x1 and y0 < y < y1:
            u, v = ob.local(x, y)
            if point_box_distance(u, v, ob.half_depth, ob.half_width) < ROBOT_RADIUS - _EPS:
                return True
    return False
