"""Zones, start spots and machine placement (rules §2)."""

from __future__ import annotations

import math
import random

import pytest

from sim_ctrl.protocol.vocabulary import MachineSide, MachineType, Team, machine_names
from sim_ctrl.sim import field
from sim_ctrl.sim.field import (
    FIXED_ZONES,
    INSERTION_AREAS,
    MACHINE_DEPTH,
    MACHINE_WIDTH,
    ROBOT_RADIUS,
    SIDE_OFFSET,
    START_SPOTS,
    WALL_CLEARANCE,
    MachinePlacement,
    allowed_yaw_steps,
    mirror_zone,
    place_machines,
    zone_center,
    zone_of,
    zone_rect,
)

SEEDS = range(200)
TOL = 1e-9


@pytest.fixture(scope="module")
def placements() -> dict[int, dict[str, MachinePlacement]]:
    return {seed: place_machines(random.Random(seed)) for seed in SEEDS}


def in_rect(point: tuple[float, float], rect: tuple[float, float, float, float]) -> bool:
    x, y = point
    x0, y0, x1, y1 = rect
    return x0 - TOL <= x <= x1 + TOL and y0 - TOL <= y <= y1 + TOL


def wall_distance(point: tuple[float, float]) -> float:
    x, y = point
    return min(x - field.FIELD_X_MIN, field.FIELD_X_MAX - x, y - field.FIELD_Y_MIN, 6.0 - y)


# --- zone geometry ---


@pytest.mark.parametrize(
    ("zone", "rect"),
    [
        (1, (0.0, 0.0, 2.0, 1.5)),
        (4, (0.0, 4.5, 2.0, 6.0)),
        (9, (4.0, 0.0, 6.0, 1.5)),
        (12, (4.0, 4.5, 6.0, 6.0)),
        (13, (-2.0, 0.0, 0.0, 1.5)),
        (16, (-2.0, 4.5, 0.0, 6.0)),
        (21, (-6.0, 0.0, -4.0, 1.5)),
        (24, (-6.0, 4.5, -4.0, 6.0)),
        (6, (2.0, 1.5, 4.0, 3.0)),
    ],
)
def test_zone_rect_examples(zone: int, rect: tuple[float, float, float, float]) -> None:
    """Rules §2.2: Z1 = [0,2]×[0,1.5], Z4 = [0,2]×[4.5,6], Z9 = [4,6]×[0,1.5],
    Z12 = [4,6]×[4.5,6]; Z(k+12) is the mirror image x -> -x."""
    assert zone_rect(zone) == rect
    x0, y0, x1, y1 = rect
    assert zone_center(zone) == ((x0 + x1) / 2, (y0 + y1) / 2)


def test_zones_tile_the_field_and_mirror() -> None:
    """Rules §2.1–§2.2: 24 zones of 2 m × 1.5 m cover the 12 m × 6 m arena; Zk <-> Z(k+12)."""
    area = 0.0
    for zone in range(1, 25):
        x0, y0, x1, y1 = zone_rect(zone)
        assert (x1 - x0, y1 - y0) == (2.0, 1.5)
        area += (x1 - x0) * (y1 - y0)
        assert zone_of(*zone_center(zone)) == zone
        assert mirror_zone(mirror_zone(zone)) == zone
        mx0, my0, mx1, my1 = zone_rect(mirror_zone(zone))
        assert (mx0, my0, mx1, my1) == (-x1, y0, -x0, y1)
        assert field.zone_half(zone) is (Team.CYAN if zone <= 12 else Team.MAGENTA)
    assert area == 72.0
    assert mirror_zone(4) == 16 and mirror_zone(21) == 9


def test_zone_of_borders_and_outside() -> None:
    """Rules §2.2: every point of the field is in exactly one zone; outside is None."""
    assert zone_of(0.0, 0.0) == 1
    assert zone_of(6.0, 6.0) == 12
    assert zone_of(-6.0, 0.0) == 21
    assert zone_of(-2.0, 1.0) == 13  # border belongs to the zone on its right
    assert zone_of(2.0, 1.5) == 6
    assert zone_of(-0.001, 5.9) == 16
    assert zone_of(4.5, -0.5) is None
    assert zone_of(6.01, 3.0) is None
    rng = random.Random(1)
    for _ in range(500):
        x, y = rng.uniform(-6, 6), rng.uniform(0, 6)
        zone = zone_of(x, y)
        assert zone is not None and in_rect((x, y), zone_rect(zone))


@pytest.mark.parametrize("bad", [0, 25, -1])
def test_bad_zone_numbers(bad: int) -> None:
    """Rules §2.1: zones are Z1..Z24."""
    with pytest.raises(ValueError, match=r"1\.\.24"):
        zone_rect(bad)
    with pytest.raises(ValueError):
        mirror_zone(bad)


def test_start_spots_in_insertion_areas() -> None:
    """Rules §2.3: three start spots per team in the insertion area below y = 0, mirrored."""
    for team in Team:
        spots = START_SPOTS[team]
        assert len(spots) == 3
        for spot in spots:
            assert in_rect(spot, INSERTION_AREAS[team])
            assert zone_of(*spot) is None
    assert START_SPOTS[Team.CYAN] == [(3.5, -0.5), (4.5, -0.5), (5.5, -0.5)]
    assert START_SPOTS[Team.MAGENTA] == [(-x, y) for x, y in START_SPOTS[Team.CYAN]]


def test_allowed_yaws() -> None:
    """[SIM] §2.8: multiples of 45°; next to the top and bottom walls not facing them."""
    for zone in range(1, 25):
        row = (zone - 1) % 4
        expected = [0, 1, 3, 4, 5, 7] if row in (0, 3) else list(range(8))
        assert allowed_yaw_steps(zone) == expected


# --- machine placement ---


def test_machine_geometry() -> None:
    """Rules §2.9 footprint 0.35 × 0.7 m; sides at SIDE_OFFSET along ±yaw; yaw normalised."""
    m = MachinePlacement("C-RS1", Team.CYAN, MachineType.RS, 6, 3.0, 2.25, -math.pi / 2)
    assert m.yaw == pytest.approx(3 * math.pi / 2)
    assert m.input_point == pytest.approx((3.0, 2.25 - SIDE_OFFSET))
    assert m.output_point == pytest.approx((3.0, 2.25 + SIDE_OFFSET))
    assert m.side_point(MachineSide.INPUT) == m.input_point
    corners = m.footprint()
    xs = sorted(x for x, _ in corners)
    ys = sorted(y for _, y in corners)
    # yaw 270°: depth along y, the long axis along x
    assert xs[-1] - xs[0] == pytest.approx(MACHINE_WIDTH)
    assert ys[-1] - ys[0] == pytest.approx(MACHINE_DEPTH)
    assert MachinePlacement(**{**m.__dict__, "yaw": 2 * math.pi}).yaw == 0.0
    assert MachinePlacement.from_dict(m.to_dict()).to_dict() == m.to_dict()


def test_placement_is_deterministic(placements: dict[int, dict[str, MachinePlacement]]) -> None:
    """Rules decisions: one seeded generator per game, the same seed gives the same game."""
    assert place_machines(random.Random(7)) == placements[7]
    distinct = {
        tuple(sorted((n, p.zone, p.yaw) for n, p in pl.items())) for pl in placements.values()
    }
    assert len(distinct) == len(SEEDS)


def test_draw_sequence_is_the_documented_one() -> None:
    """Rules §2.6 (a)–(c) and [SIM] §2.8: the draws are shuffle, randint r, randint c, six yaw
    choices; the caller's next draw depends on exactly that."""
    for seed in range(20):
        rng = random.Random(seed)
        placement = place_machines(rng)
        ref = random.Random(seed)
        zones = list(range(1, 13))
        ref.shuffle(zones)
        r, c = ref.randint(1, 2), ref.randint(1, 2)
        for suffix in ("BS", "DS", "RS1", "RS2", "CS1", "CS2"):
            cyan, magenta = placement[f"C-{suffix}"], placement[f"M-{suffix}"]
            first = cyan if cyan.zone <= 12 else magenta
            step = ref.choice(allowed_yaw_steps(first.zone))
            assert first.yaw == pytest.approx(step * math.pi / 4)
        assert (r, c) == swapped_pairs(placement)
        assert rng.getstate() == ref.getstate()


def swapped_pairs(placement: dict[str, MachinePlacement]) -> tuple[int, int]:
    (r,) = [i for i in (1, 2) if placement[f"C-RS{i}"].zone > 12]
    (c,) = [i for i in (1, 2) if placement[f"C-CS{i}"].zone > 12]
    return r, c


def test_zones_follow_the_swap_rule(placements: dict[int, dict[str, MachinePlacement]]) -> None:
    """Rules §2.5 fixed BS/DS zones and §2.6: shuffled Z1..Z12 without Z4, Z9 give C-RS1,
    C-RS2, C-CS1, C-CS2 their zones, the magenta namesakes the mirrors, then C-RSr <-> M-RSr
    and C-CSc <-> M-CSc exchange zones."""
    for seed, placement in placements.items():
        assert list(placement) == machine_names(Team.CYAN) + machine_names(Team.MAGENTA)
        for name, zone in FIXED_ZONES.items():
            assert placement[name].zone == zone
        ref = random.Random(seed)
        zones = list(range(1, 13))
        ref.shuffle(zones)
        free = [z for z in zones if z not in (4, 9)]
        r, c = ref.randint(1, 2), ref.randint(1, 2)
        for suffix, zone in zip(("RS1", "RS2", "CS1", "CS2"), free, strict=False):
            swapped = suffix in (f"RS{r}", f"CS{c}")
            cyan_zone, magenta_zone = (
                (mirror_zone(zone), zone) if swapped else (zone, mirror_zone(zone))
            )
            assert placement[f"C-{suffix}"].zone == cyan_zone, seed
            assert placement[f"M-{suffix}"].zone == magenta_zone, seed


def test_swap_rule_result(placements: dict[int, dict[str, MachinePlacement]]) -> None:
    """Rules §2.6 result: 12 distinct zones, 6 machines per half, each team exactly one RS and
    one CS on the opponent's half, namesakes in mirrored zones."""
    for placement in placements.values():
        zones = [p.zone for p in placement.values()]
        assert len(set(zones)) == 12
        assert sum(z <= 12 for z in zones) == 6
        for team in Team:
            away = [
                p.type
                for p in placement.values()
                if p.team is team and field.zone_half(p.zone) is team.other
            ]
            assert sorted(away) == [MachineType.CS, MachineType.RS]
        for name in machine_names(Team.CYAN):
            assert placement["M" + name[1:]].zone == mirror_zone(placement[name].zone)


def test_poses(placements: dict[int, dict[str, MachinePlacement]]) -> None:
    """[SIM] §2.8: yaw a multiple of 45°, machine and side points inside the zone, side points
    at least WALL_CLEARANCE from the walls, footprint at least ROBOT_RADIUS inside the zone
    (so the lanes on the zone borders stay free)."""
    for placement in placements.values():
        for p in placement.values():
            rect = zone_rect(p.zone)
            assert 0.0 <= p.yaw < 2 * math.pi
            step = p.yaw / (math.pi / 4)
            assert step == pytest.approx(round(step), abs=1e-9)
            assert in_rect((p.x, p.y), rect)
            x0, y0, x1, y1 = rect
            inner = (x0 + ROBOT_RADIUS, y0 + ROBOT_RADIUS, x1 - ROBOT_RADIUS, y1 - ROBOT_RADIUS)
            for corner in p.footprint():
                assert in_rect(corner, inner), p
            for point in (p.input_point, p.output_point):
                assert in_rect(point, rect), p
                assert wall_distance(point) >= WALL_CLEARANCE - TOL, p
                assert math.dist(point, (p.x, p.y)) == pytest.approx(SIDE_OFFSET)


def test_mirrored_poses(placements: dict[int, dict[str, MachinePlacement]]) -> None:
    """Rules §11.3 mirroring, [SIM] §2.8: the pair's machine in the mirrored zone has
    x -> -x, yaw -> π - yaw, so its input and output points mirror too."""
    for placement in placements.values():
        for name in machine_names(Team.CYAN):
            a, b = placement[name], placement["M" + name[1:]]
            assert (b.x, b.y) == pytest.approx((-a.x, a.y))
            assert math.cos(b.yaw) == pytest.approx(-math.cos(a.yaw))
            assert math.sin(b.yaw) == pytest.approx(math.sin(a.yaw))
            for pa, pb in ((a.input_point, b.input_point), (a.output_point, b.output_point)):
                assert pb == pytest.approx((-pa[0], pa[1]))
