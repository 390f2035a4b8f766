"""Every tunable number of the simulated game, in one place, with its unit.

`RulesConfig` is what a game is played with; its defaults are the competition
rules and the decisions in `docs/rules.md` (cited per
field). A tournament or a test changes a field with `RulesConfig(**overrides)`
or `RulesConfig.from_dict`; the report records the whole configuration.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any

Range = tuple[float, float]


@dataclass(frozen=True)
class RulesConfig:
    # --- game flow (rules, decisions; §1.1, §1.5) ---
    production_time: float = 900.0
    """Length of the production phase, game seconds."""
    overtime: float = 300.0
    """Extra game seconds played when the scores are tied at production_time."""
    game_state_period: float = 1.0
    """Period of the game_state notification to agents, game seconds (§9.4)."""

    # --- machines (§3) ---
    broken_duration: float = 30.0
    """Time a BROKEN machine stays broken, game seconds (§3.6, §3.8)."""
    wait_idle_duration: float = 5.0
    """WAIT-IDLE to IDLE after the output was emptied, game seconds (§3.3 step 7)."""
    bs_dispense_time: Range = (3.0, 5.0)
    """Base station dispense duration, uniform range, game seconds ([RB] "minimum time")."""
    rs_processing_time: Range = (40.0, 60.0)
    """Ring mount duration, uniform range in game seconds ([RB] table, §3.6)."""
    cs_processing_time: Range = (15.0, 25.0)
    """Cap retrieve/mount duration, uniform range in game seconds ([RB] table, §3.6)."""
    ds_processing_time: Range = (20.0, 40.0)
    """Delivery duration, uniform range in game seconds ([RB] table, §3.6)."""
    output_transfer_time: float = 1.0
    """PROCESSED to READY-AT-OUTPUT: the conveyor moving the piece, game seconds."""
    down_duration: tuple[int, int] = (30, 60)
    """Planned maintenance length, uniform integer range in game seconds (docs/rules.md)."""
    max_loaded_bases: int = 3
    """Additional bases an RS slide holds; one more breaks it (§3.6, §3.7 item 7)."""
    shelf_slots: int = 3
    """Cap carriers on a cap-station shelf, refilled when all are taken (docs/rules.md)."""
    cs1_cap_color: str = "CAP_GREY"
    """Caps on the CS1 shelf (docs/rules.md, [SIM] convention)."""
    cs2_cap_color: str = "CAP_BLACK"
    """Caps on the CS2 shelf (docs/rules.md, [SIM] convention)."""
    carrier_base_color: str = "BASE_CLEAR"
    """Base colour of the shelf's cap carriers; no order asks for it ([RB] §5.2.3)."""

    # --- communication (docs/protocol.md) ---
    prepare_loss_probability: float = 0.1
    """Chance that a prepare message is lost and has no effect (docs/protocol.md)."""

    # --- robots (docs/protocol.md) ---
    robot_speed: float = 0.6
    """Mean driving speed along the navgraph, metres per game second."""
    travel_noise: Range = (0.9, 1.3)
    """Factor on the nominal travel time, uniform range (uncontrollable durations)."""
    drive_into_field_time: Range = (8.0, 12.0)
    """From the insertion area to the field entry node, game seconds (after `wait`)."""
    align_time: Range = (3.0, 6.0)
    """Fine alignment at a machine side before a grab or a put, game seconds."""
    grab_time: Range = (4.0, 7.0)
    """Picking a workpiece from a conveyor or a shelf, game seconds."""
    put_time: Range = (4.0, 7.0)
    """Putting a workpiece onto a conveyor or a slide, game seconds."""
    gripper_time: float = 1.0
    """Opening or closing the gripper, game seconds."""
    grab_failure_probability: float = 0.02
    """Chance that a grab misses: the skill fails, the workpiece stays (§8 skills)."""
    drop_probability: float = 0.01
    """Chance that a put drops the workpiece: the skill fails, the workpiece is lost."""
    place_wait_timeout: float = 15.0
    """How long a robot waits for a machine side held by another robot, game seconds."""
    max_robots: int = 3
    """Robots per team (rulebook §5)."""

    # --- agents ---
    max_rounds_per_instant: int = 20
    """Agent calls at one game instant before time moves on (guards a chatty agent)."""
    max_requests_per_step: int = 200
    """Requests applied from one in-process agent call; the rest are dropped with one error."""

    extra: dict[str, Any] = field(default_factory=dict)
    """Free-form settings recorded in the report (e.g. who changed what)."""

    def __post_init__(self) -> None:
        for spec in fields(self):
            if spec.name == "extra":
                continue
            value = getattr(self, spec.name)
            default = spec.default
            problem = _check_value(spec.name, value, default)
            if problem:
                raise ValueError(f"rules option {spec.name}: {problem}")

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RulesConfig:
        """Build from a (partial) dict; unknown keys are an error naming them."""
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise ValueError(f"unknown rules option(s): {', '.join(unknown)}")
        values: dict[str, Any] = {}
        for key, value in data.items():
            values[key] = tuple(value) if isinstance(value, list) else value
        return cls(**values)

    def deterministic(self) -> RulesConfig:
        """This configuration without chance failures: for scripted tests."""
        return RulesConfig.from_dict(
            {
                **{k: v for k, v in self.to_dict().items()},
                "prepare_loss_probability": 0.0,
                "grab_failure_probability": 0.0,
                "drop_probability": 0.0,
            }
        )


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


AT_LEAST_ONE = frozenset(
    {"max_rounds_per_instant", "max_requests_per_step", "shelf_slots", "max_robots"}
)
"""Options that make no game at 0 (agents never called, no caps, no robots)."""
AT_MOST = {"shelf_slots": 3, "max_robots": 3}
"""A shelf has three spots (LEFT, MIDDLE, RIGHT); a team at most three robots."""
COLOR_OPTIONS = {
    "cs1_cap_color": ("CAP_BLACK", "CAP_GREY"),
    "cs2_cap_color": ("CAP_BLACK", "CAP_GREY"),
    "carrier_base_color": ("BASE_RED", "BASE_BLACK", "BASE_SILVER", "BASE_CLEAR"),
}


def _is_whole(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_value(name: str, value: Any, default: Any) -> str:
    """Return what is wrong with `value` for an option whose default is `default`."""
    if isinstance(default, tuple):
        whole = all(_is_whole(bound) for bound in default)
        kind = _is_whole if whole else _is_number
        if not (isinstance(value, tuple) and len(value) == 2 and all(map(kind, value))):
            what = "whole numbers" if whole else "numbers"
            shown = list(value) if isinstance(value, tuple) else value
            return f"expected [low, high] ({what}), got {shown!r}"
        if value[0] > value[1] or value[0] < 0:
            return f"expected 0 <= low <= high, got {list(value)}"
        return ""
    if isinstance(default, bool):
        return "" if isinstance(value, bool) else f"expected true or false, got {value!r}"
    if isinstance(default, int):
        if not _is_whole(value) or value < 0:
            return f"expected a whole number >= 0, got {value!r}"
        if name in AT_LEAST_ONE and value < 1:
            return "must be at least 1"
        if name in AT_MOST and value > AT_MOST[name]:
            return f"must be at most {AT_MOST[name]}"
        return ""
    if isinstance(default, float):
        if not _is_number(value) or value < 0:
            return f"expected a number >= 0, got {value!r}"
        if name.endswith("_probability") and value > 1:
            return f"expected a probability in [0, 1], got {value!r}"
        if name in ("robot_speed", "production_time", "game_state_period") and value == 0:
            return "must be more than 0"
        return ""
    if isinstance(default, str):
        if not isinstance(value, str):
            return f"expected a string, got {value!r}"
        if name in COLOR_OPTIONS and value not in COLOR_OPTIONS[name]:
            return f"expected one of {', '.join(COLOR_OPTIONS[name])}, got {value!r}"
        return ""
    return ""
