"""The playing field: zones, insertion areas and where the machines stand.

Geometry follows rules §2.2–§2.3 (12 m × 6 m arena, 24 zones of 2 m × 1.5 m,
insertion areas below the bottom wall), the random placement follows the
referee box's mirror-and-swap rule (§2.6), and the pose of a machine inside its
zone is our own convention (**[SIM]** §2.8, documented in `place_machines`).

The simulator's `Game` calls `place_machines(rng)` once per game, before it
draws any other game parameter from the same generator; `navgraph` builds the
robots' navigation graph from the result. Nothing here keeps state.
"""

from __future__ import annotations

import logging
import math
import random
from dataclasses import dataclass
from typing import Any

from sim_ctrl.protocol.vocabulary import MACHINE_SUFFIXES, MachineSide, MachineType, Team

logger = logging.getLogger(__name__)

TAU = 2.0 * math.pi

# --- arena (rules §2.2) ---
FIELD_X_MIN = -6.0
"""Left wall (magenta side), metres."""
FIELD_X_MAX = 6.0
"""Right wall (cyan side), metres."""
FIELD_Y_MIN = 0.0
"""Bottom wall, the one next to the insertion areas, metres."""
FIELD_Y_MAX = 6.0
"""Top wall, metres."""
ZONE_WIDTH = 2.0
"""Zone extent along x, metres (§2.2)."""
ZONE_HEIGHT = 1.5
"""Zone extent along y, metres (§2.2)."""
ZONES_PER_HALF = 12
"""Cyan zones are Z1..Z12, magenta zones Z13..Z24 (§2.1)."""
ZONE_COUNT = 2 * ZONES_PER_HALF
ZONE_ROWS = 4
"""Zones per column: Zk has row (k-1) mod 4 and column (k-1) div 4 (§2.2)."""

# --- machines (rules §2.9 and [SIM] §2.8) ---
MACHINE_DEPTH = 0.35
"""Machine extent along its yaw direction (input to output), metres (§2.9)."""
MACHINE_WIDTH = 0.7
"""Machine extent across its yaw direction (the long, conveyor axis), metres (§2.9)."""
SIDE_OFFSET = 0.6
"""Distance from the machine centre to where a robot stands at a side, metres:
half the machine depth, a robot radius and some room to align."""
WALL_CLEARANCE = 0.35
"""Minimal distance of a machine side point from a field wall, metres, so a
robot standing there does not touch the wall."""
ROBOT_RADIUS = 0.2
"""Radius of the circle a robot occupies, metres. The inflated footprint of a
machine (footprint grown by this) stays inside its zone, so the lanes on the
zone borders are always free for driving."""
YAW_STEPS = 8
"""Machine yaws are multiples of 360° / YAW_STEPS = 45° ([SIM] §2.8)."""
YAW_STEP = TAU / YAW_STEPS

FIXED_ZONES: dict[str, int] = {"C-BS": 9, "C-DS": 4, "M-BS": 21, "M-DS": 16}
"""Zones of the base and delivery stations, the same in every game (§2.5)."""

# --- insertion areas (rules §2.3, approximate, §13.3) ---
INSERTION_AREAS: dict[Team, tuple[float, float, float, float]] = {
    Team.CYAN: (3.0, -1.0, 6.0, 0.0),
    Team.MAGENTA: (-6.0, -1.0, -3.0, 0.0),
}
"""(x0, y0, x1, y1) of each team's insertion area, outside the bottom wall."""
START_SPOTS: dict[Team, list[tuple[float, float]]] = {
    Team.CYAN: [(3.5, -0.5), (4.5, -0.5), (5.5, -0.5)],
    Team.MAGENTA: [(-3.5, -0.5), (-4.5, -0.5), (-5.5, -0.5)],
}
"""Where each team's robots start; index 0 is robot 1 (§2.3)."""

_EPS = 1e-9


def _check_zone(zone: int) -> None:
    if not isinstance(zone, int) or not 1 <= zone <= ZONE_COUNT:
        raise ValueError(f"zone must be an integer in 1..{ZONE_COUNT}, got {zone!r}")


def zone_rect(zone: int) -> tuple[float, float, float, float]:
    """The rectangle a zone covers (rules §2.2).

    Args:
        zone: Zone number, 1..24 (Z1..Z12 cyan, Z13..Z24 magenta).

    Returns:
        (x0, y0, x1, y1) with x0 < x1 and y0 < y1, in metres.

    Raises:
        ValueError: For a zone number outside 1..24.
    """
    _check_zone(zone)
    k = zone if zone <= ZONES_PER_HALF else zone - ZONES_PER_HALF
    col, row = divmod(k - 1, ZONE_ROWS)
    y0 = ZONE_HEIGHT * row
    if zone <= ZONES_PER_HALF:
        x0, x1 = ZONE_WIDTH * col, ZONE_WIDTH * (col + 1)
    else:
        x0, x1 = -ZONE_WIDTH * (col + 1), -ZONE_WIDTH * col
    return (x0, y0, x1, y0 + ZONE_HEIGHT)


def zone_center(zone: int) -> tuple[float, float]:
    """The centre of a zone (rules §2.2).

    Raises:
        ValueError: For a zone number outside 1..24.
    """
    x0, y0, x1, y1 = zone_rect(zone)
    return ((x0 + x1) / 2.0, (y0 + y1) / 2.0)


def zone_name(zone: int) -> str:
    """The referee's symbol for a zone: 9 -> "Z9"."""
    _check_zone(zone)
    return f"Z{zone}"


def mirror_zone(zone: int) -> int:
    """The zone on the other half, Zk <-> Z(k+12) (rules §2.1).

    Raises:
        ValueError: For a zone number outside 1..24.
    """
    _check_zone(zone)
    return zone + ZONES_PER_HALF if zone <= ZONES_PER_HALF else zone - ZONES_PER_HALF


def zone_half(zone: int) -> Team:
    """The team whose primary half holds the zone: cyan for Z1..Z12 (§2.1)."""
    _check_zone(zone)
    return Team.CYAN if zone <= ZONES_PER_HALF else Team.MAGENTA


def inside_field(x: float, y: float, margin: float = 0.0) -> bool:
    """Whether a point lies inside the walls, at least `margin` metres from each."""
    return (
        FIELD_X_MIN + margin <= x <= FIELD_X_MAX - margin
        and FIELD_Y_MIN + margin <= y <= FIELD_Y_MAX - margin
    )


def zone_of(x: float, y: float) -> int | None:
    """The zone containing a point (rules §2.2).

    A point on a border between two zones belongs to the zone with the larger
    y and, along x, to the zone farther from the left wall; x = 0 is cyan. The
    walls themselves belong to the adjacent zone.

    Returns:
        The zone number, or None for a point outside the field.
    """
    if not inside_field(x, y):
        return None
    row = min(int(y // ZONE_HEIGHT), ZONE_ROWS - 1)
    if x >= 0.0:
        col = min(int(x // ZONE_WIDTH), 2)
        return 1 + col * ZONE_ROWS + row
    col = min(int(-x // ZONE_WIDTH), 2)
    # -x on a border (e.g. x = -2) is the right edge of the zone farther out.
    if col > 0 and -x == col * ZONE_WIDTH:
        col -= 1
    return 1 + ZONES_PER_HALF + col * ZONE_ROWS + row


def _normalise_yaw(yaw: float) -> float:
    out = yaw % TAU
    return 0.0 if out >= TAU - _EPS or out < _EPS else out


@dataclass(frozen=True)
class MachinePlacement:
    """Where one machine stands and which way it faces ([SIM] §2.8).

    The machine is a MACHINE_DEPTH × MACHINE_WIDTH rectangle around (x, y);
    its long axis is perpendicular to the yaw direction. The input side faces
    along yaw, the output side against it.

    Attributes:
        name: Machine name, e.g. "C-RS1" (§2.4).
        team: Owning team.
        type: Machine type.
        zone: Zone number, 1..24.
        x: Centre x, metres.
        y: Centre y, metres.
        yaw: Direction the input side faces, radians, normalised to [0, 2π).
    """

    name: str
    team: Team
    type: MachineType
    zone: int
    x: float
    y: float
    yaw: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "yaw", _normalise_yaw(self.yaw))

    @property
    def input_point(self) -> tuple[float, float]:
        """Where a robot stands to use the input side: centre + SIDE_OFFSET along yaw."""
        return (
            self.x + SIDE_OFFSET * math.cos(self.yaw),
            self.y + SIDE_OFFSET * math.sin(self.yaw),
        )

    @property
    def output_point(self) -> tuple[float, float]:
        """Where a robot stands to use the output side: centre - SIDE_OFFSET along yaw."""
        return (
            self.x - SIDE_OFFSET * math.cos(self.yaw),
            self.y - SIDE_OFFSET * math.sin(self.yaw),
        )

    def side_point(self, side: MachineSide) -> tuple[float, float]:
        """`input_point` or `output_point`, by side."""
        return self.input_point if side is MachineSide.INPUT else self.output_point

    def footprint(self, margin: float = 0.0) -> list[tuple[float, float]]:
        """The corners of the machine's rectangle, counter-clockwise.

        Args:
            margin: Grow the rectangle by this much on every side, metres
                (a sharp-cornered superset of the footprint inflated by a disc).

        Returns:
            Four (x, y) corners, starting at the output-side right corner.
        """
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        a = MACHINE_DEPTH / 2.0 + margin
        b = MACHINE_WIDTH / 2.0 + margin
        return [
            (self.x + u * c - v * s, self.y + u * s + v * c)
            for u, v in ((-a, -b), (a, -b), (a, b), (-a, b))
        ]

    def mirrored(self) -> MachinePlacement:
        """The namesake on the other team at the mirrored pose: x -> -x, yaw -> π - yaw."""
        return MachinePlacement(
            name=f"{self.team.other.prefix}{self.name[1:]}",
            team=self.team.other,
            type=self.type,
            zone=mirror_zone(self.zone),
            x=-self.x,
            y=self.y,
            yaw=math.pi - self.yaw,
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (x, y rounded to mm, yaw to 1e-6 rad)."""
        return {
            "name": self.name,
            "team": str(self.team),
            "type": str(self.type),
            "zone": self.zone,
            "x": round(self.x, 3),
            "y": round(self.y, 3),
            "yaw": round(self.yaw, 6),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MachinePlacement:
        """Inverse of `to_dict`."""
        return cls(
            name=str(data["name"]),
            team=Team(data["team"]),
            type=MachineType(data["type"]),
            zone=int(data["zone"]),
            x=float(data["x"]),
            y=float(data["y"]),
            yaw=float(data["yaw"]),
        )


def _axis_interval(
    lo_zone: float, hi_zone: float, lo_wall: float, hi_wall: float, side: float, body: float
) -> tuple[float, float]:
    """Allowed centre coordinates along one axis.

    `side` is the side points' offset from the centre along the axis, `body`
    the half-extent of the inflated footprint along the axis.
    """
    lo = max(lo_zone + side, lo_zone + body, lo_wall + WALL_CLEARANCE + side)
    hi = min(hi_zone - side, hi_zone - body, hi_wall - WALL_CLEARANCE - side)
    return lo, hi


def pose_in_zone(zone: int, yaw: float) -> tuple[float, float] | None:
    """The centre of a machine with this yaw in this zone ([SIM] §2.8).

    Start at the zone centre and shift it as little as needed so that both
    side points are inside the zone and at least WALL_CLEARANCE from every
    wall, and the footprint grown by ROBOT_RADIUS stays inside the zone.

    Args:
        zone: Zone number, 1..24.
        yaw: Machine yaw, radians.

    Returns:
        (x, y) of the centre, or None when no such centre exists (a machine
        facing a wall from a zone next to it).
    """
    x0, y0, x1, y1 = zone_rect(zone)
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    body_x = c * MACHINE_DEPTH / 2.0 + s * MACHINE_WIDTH / 2.0 + ROBOT_RADIUS
    body_y = s * MACHINE_DEPTH / 2.0 + c * MACHINE_WIDTH / 2.0 + ROBOT_RADIUS
    lo_x, hi_x = _axis_interval(x0, x1, FIELD_X_MIN, FIELD_X_MAX, SIDE_OFFSET * c, body_x)
    lo_y, hi_y = _axis_interval(y0, y1, FIELD_Y_MIN, FIELD_Y_MAX, SIDE_OFFSET * s, body_y)
    if lo_x > hi_x + _EPS or lo_y > hi_y + _EPS:
        return None
    cx, cy = zone_center(zone)
    return (min(max(cx, lo_x), hi_x), min(max(cy, lo_y), hi_y))


def allowed_yaw_steps(zone: int) -> list[int]:
    """The yaws, in steps of YAW_STEP, a machine may have in a zone ([SIM] §2.8).

    All eight for zones away from the top and bottom walls; in the rows along
    them (Z1, Z5, Z9, Z4, Z8, Z12 and mirrors) 90° and 270° are excluded,
    because a side point would then be outside the zone or too close to the
    wall.

    Returns:
        Increasing step numbers k in 0..7 (yaw = k · 45°).
    """
    return [k for k in range(YAW_STEPS) if pose_in_zone(zone, k * YAW_STEP) is not None]


def _placement(name: str, zone: int, yaw: float) -> MachinePlacement:
    pose = pose_in_zone(zone, yaw)
    if pose is None:  # pragma: no cover - allowed_yaw_steps rules this out
        raise ValueError(f"{name}: no valid pose in {zone_name(zone)} at yaw {yaw:.3f}")
    team = Team.CYAN if name.startswith(Team.CYAN.prefix) else Team.MAGENTA
    return MachinePlacement(
        name=name,
        team=team,
        type=MachineType(name.split("-", 1)[1][:2]),
        zone=zone,
        x=pose[0],
        y=pose[1],
        yaw=yaw,
    )


def place_machines(rng: random.Random) -> dict[str, MachinePlacement]:
    """Draw the zones and poses of all 12 machines for one game (rules §2.5, §2.6, §2.8).

    The draws from `rng`, in this exact order (the caller draws its other game
    parameters from the same generator afterwards, so this sequence is part
    of the game's reproducibility):

    1. `rng.shuffle(zones)` on the list [1, 2, ..., 12] (§2.6 a). Z4 and Z9
       (C-DS, C-BS) are then removed; C-RS1, C-RS2, C-CS1, C-CS2 take the next
       four zones in this order, each magenta namesake the mirrored zone
       (§2.6 b).
    2. `r = rng.randint(1, 2)`, then 3. `c = rng.randint(1, 2)`: C-RSr and
       M-RSr exchange zones, and so do C-CSc and M-CSc (§2.6 c).
    4. Six `rng.choice(allowed_yaw_steps(zone))` calls, one per mirrored
       pair in the order BS, DS, RS1, RS2, CS1, CS2, where zone is the zone of
       the pair's machine on the cyan half. That machine gets yaw k · 45° and
       the centre `pose_in_zone(zone, yaw)`; the other machine of the pair,
       in the mirrored zone, gets the mirrored pose (x -> -x, yaw -> π - yaw).

    Args:
        rng: The game's seeded generator.

    Returns:
        Placement by machine name, cyan machines first, each team in the
        order of `machine_names` (BS, DS, RS1, RS2, CS1, CS2).
    """
    zones = list(range(1, ZONES_PER_HALF + 1))
    rng.shuffle(zones)
    fixed = set(FIXED_ZONES.values())
    free = [z for z in zones if z not in fixed]

    zone_by_name = dict(FIXED_ZONES)
    for suffix, zone in zip(("RS1", "RS2", "CS1", "CS2"), free, strict=False):
        zone_by_name[f"C-{suffix}"] = zone
        zone_by_name[f"M-{suffix}"] = mirror_zone(zone)

    r = rng.randint(1, 2)
    c = rng.randint(1, 2)
    for suffix in (f"RS{r}", f"CS{c}"):
        cyan, magenta = f"C-{suffix}", f"M-{suffix}"
        zone_by_name[cyan], zone_by_name[magenta] = zone_by_name[magenta], zone_by_name[cyan]

    placed: dict[str, MachinePlacement] = {}
    for suffix in MACHINE_SUFFIXES:
        cyan, magenta = f"C-{suffix}", f"M-{suffix}"
        first, second = (cyan, magenta) if zone_by_name[cyan] <= ZONES_PER_HALF else (magenta, cyan)
        zone = zone_by_name[first]
        step = rng.choice(allowed_yaw_steps(zone))
        machine = _placement(first, zone, step * YAW_STEP)
        placed[first] = machine
        placed[second] = machine.mirrored()

    order = [f"{team.prefix}-{suffix}" for team in Team for suffix in MACHINE_SUFFIXES]
    result = {name: placed[name] for name in order}
    logger.debug(
        "machine zones: %s (swapped RS%d, CS%d)",
        ", ".join(f"{n} {zone_name(p.zone)}" for n, p in result.items()),
        r,
        c,
    )
    return result
