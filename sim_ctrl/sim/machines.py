"""The four MPS station types and their state machines (rules §3–§5).

A `Machine` reacts to three kinds of input: a prepare (already checked for
ownership and loss by the referee), a workpiece put on its input or its slide
by a robot, and a workpiece taken from its output. It walks the refbox states
IDLE → PREPARED → PROCESSING → PROCESSED → READY-AT-OUTPUT → WAIT-IDLE → IDLE,
breaks for every cause of rules §3.7, recovers after 30 s (§3.8) and goes DOWN
for its planned maintenance (§3.9). The `Game` is its `MachineHost`: it gets
every state change, the points for additional bases and the deliveries.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any, Protocol

from sim_ctrl.protocol.vocabulary import (
    BaseColor,
    CapColor,
    CsOperation,
    MachineSide,
    MachineState,
    MachineType,
    RingColor,
    ShelfSpot,
    Team,
)
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.engine import Engine, Timer
from sim_ctrl.sim.scoring import additional_base_entry
from sim_ctrl.sim.workpieces import MAX_RINGS, Workpiece, WorkpieceFactory

log = logging.getLogger(__name__)

PRODUCT_BASE_COLORS = (BaseColor.RED, BaseColor.BLACK, BaseColor.SILVER)
# States in which a workpiece at the input breaks the machine (rules §3.7 item 4).
INPUT_BREAKS = frozenset(
    {
        MachineState.IDLE,
        MachineState.PROCESSED,
        MachineState.READY_AT_OUTPUT,
        MachineState.WAIT_IDLE,
    }
)


class MachineHost(Protocol):
    """What a machine needs from the game that owns it."""

    engine: Engine
    config: RulesConfig
    workpieces: WorkpieceFactory

    def machine_changed(self, machine: Machine, reason: str = "") -> None: ...

    def award(self, team: Team, points: int, reason: str) -> None: ...

    def delivered(self, machine: Machine, piece: Workpiece, gate: int) -> None: ...

    def workpiece_lost(self, piece: Workpiece, reason: str) -> None: ...


class Machine:
    """One station; subclasses add the type-specific prepare and processing."""

    type: MachineType

    def __init__(self, host: MachineHost, name: str, team: Team, zone: int):
        self.host = host
        self.name = name
        self.team = team
        self.zone = zone
        self._info_strings = (str(self.type), str(team), f"Z{zone}")
        """type, team_color and zone of `info`, which never change."""
        self.rng = host.engine.stream(str(team))
        """The owning team's stream: processing durations."""
        self.state = MachineState.IDLE
        self.broken_reason = ""
        self.input_piece: Workpiece | None = None  # waiting at the input (only while DOWN)
        self.inside: Workpiece | None = None
        self.output_piece: Workpiece | None = None
        self.output_side = MachineSide.OUTPUT
        self._timer: Timer | None = None
        self._timer_action: Callable[[], None] | None = None
        self._paused_remaining: float | None = None
        self._state_before_down: MachineState | None = None
        self._retrieved_while_down = False

    # ---- observation -------------------------------------------------
    def info(self) -> dict[str, Any]:
        """The machine_info entry a team sees for its own machine (rules §9.3)."""
        kind, team, zone = self._info_strings
        return {
            "name": self.name,
            "type": kind,
            "team_color": team,
            "state": str(self.state),
            "zone": zone,
        }

    def piece_at(self, side: MachineSide) -> Workpiece | None:
        """The workpiece a robot could grab at that side, if any."""
        if self.output_piece is not None and self.output_side == side:
            return self.output_piece
        return None

    # ---- timers (pausable for DOWN) ----------------------------------
    def _start_timer(self, delay: float, action: Callable[[], None]) -> None:
        self._cancel_timer()
        self._timer_action = action
        self._timer = self.host.engine.schedule(delay, self._fire_timer)

    def _fire_timer(self) -> None:
        action, self._timer, self._timer_action = self._timer_action, None, None
        if action is not None:
            action()

    def _cancel_timer(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
        self._timer = None
        self._timer_action = None

    # ---- state changes -----------------------------------------------
    def _set_state(self, state: MachineState, reason: str = "") -> None:
        self.state = state
        self.host.machine_changed(self, reason)

    def break_down(self, reason: str) -> None:
        """Enter BROKEN (rules §3.8): lose the state and every workpiece inside."""
        self._cancel_timer()
        for piece in (self.input_piece, self.inside, self.output_piece):
            if piece is not None:
                self.host.workpiece_lost(piece, f"{self.name} broke: {reason}")
        self.input_piece = self.inside = self.output_piece = None
        self.broken_reason = reason
        self._clear_preparation()
        self._set_state(MachineState.BROKEN, reason)
        self._start_timer(self.host.config.broken_duration, self._recover)

    def _recover(self) -> None:
        self.broken_reason = ""
        self._reset_after_broken()
        self._set_state(MachineState.IDLE, "recovered")

    def _reset_after_broken(self) -> None:
        """Type-specific loss of state when a broken machine recovers (§3.8)."""

    def _clear_preparation(self) -> None:
        """Forget the prepared instruction."""

    # ---- prepare ------------------------------------------------------
    def prepare(self, params: dict[str, Any]) -> str:
        """Apply a prepare that reached the machine. Returns what happened.

        A machine that is not IDLE ignores it (rules §3.2.4).
        """
        if self.state is not MachineState.IDLE:
            return f"ignored: {self.name} is {self.state}"
        problem = self._accept_prepare(params)
        if problem:
            self.break_down(problem)
            return f"broken: {problem}"
        return "accepted"

    def _accept_prepare(self, params: dict[str, Any]) -> str:
        """Store the instruction and change state; return a BROKEN reason or ""."""
        raise NotImplementedError

    def prepared_instruction(self) -> dict[str, Any]:
        return {}

    # ---- workpieces from robots ---------------------------------------
    def input_free(self) -> bool:
        return self.input_piece is None

    def feed_input(self, piece: Workpiece) -> None:
        """A robot put `piece` on the input conveyor (rules §3.3 step 2, §3.7 item 4)."""
        piece.where = f"{self.name}:input"
        if self.state is MachineState.DOWN:
            self.input_piece = piece  # handled when the machine comes up (§3.9)
            return
        self._handle_input(piece)

    def _handle_input(self, piece: Workpiece) -> None:
        if self.state is MachineState.PREPARED:
            self.inside = piece
            piece.where = f"{self.name}:inside"
            problem = self._start_processing()
            if problem:
                self.break_down(problem)
        elif self.state in INPUT_BREAKS:
            # On the input, not `inside`: in PROCESSED the product is still inside
            # and must be lost with it (§3.8), not overwritten.
            self.input_piece = piece
            self.break_down(f"workpiece at input while {self.state}")
        else:  # PROCESSING or BROKEN: the referee takes it away
            self.host.workpiece_lost(piece, f"fed into {self.name} while {self.state}")

    def _start_processing(self) -> str:
        """Enter PROCESSING; return a BROKEN reason or ""."""
        raise NotImplementedError

    def _processing(self, duration: float) -> None:
        self._set_state(MachineState.PROCESSING)
        self._start_timer(duration, self._processed)

    def _processed(self) -> None:
        self._finish_processing()
        self._set_state(MachineState.PROCESSED)
        self._start_timer(self.host.config.output_transfer_time, self._at_output)

    def _finish_processing(self) -> None:
        """Type-specific effect on the workpiece inside."""

    def _at_output(self) -> None:
        self.output_piece, self.inside = self.inside, None
        if self.output_piece is not None:
            self.output_piece.where = f"{self.name}:{self.output_side.lower()}"
        self._set_state(MachineState.READY_AT_OUTPUT)

    def take_output(self, side: MachineSide) -> Workpiece:
        """A robot grabbed the piece at `side` (rules §3.3 steps 6–7)."""
        piece = self.piece_at(side)
        if piece is None:
            raise ValueError(f"no workpiece at {self.name} {side}")
        self.output_piece = None
        if self.state is MachineState.DOWN:
            self._retrieved_while_down = True  # deferred MPS state (§3.1.2)
        else:
            self._retrieved()
        return piece

    def _retrieved(self) -> None:
        self._set_state(MachineState.WAIT_IDLE)
        self._start_timer(self.host.config.wait_idle_duration, self._back_to_idle)

    def _back_to_idle(self) -> None:
        self._clear_preparation()
        self._set_state(MachineState.IDLE)

    # ---- planned maintenance (§3.9) -----------------------------------
    def go_down(self) -> None:
        if self.state is MachineState.DOWN:
            return
        self._state_before_down = self.state
        if self._timer is not None:
            self._paused_remaining = max(self._timer.time - self.host.engine.now, 0.0)
            action = self._timer_action
            self._cancel_timer()
            self._timer_action = action
        else:
            self._paused_remaining = None
        self._set_state(MachineState.DOWN, "planned maintenance")

    def come_up(self) -> None:
        if self.state is not MachineState.DOWN or self._state_before_down is None:
            return
        previous, self._state_before_down = self._state_before_down, None
        action, remaining = self._timer_action, self._paused_remaining
        self._timer_action, self._paused_remaining = None, None
        self._set_state(previous, "maintenance over")
        if previous is MachineState.BROKEN:
            # BROKEN restarts its 30 s when the machine comes up (§3.9, [TESTED]).
            self._start_timer(self.host.config.broken_duration, self._recover)
        elif previous is MachineState.WAIT_IDLE:
            self._back_to_idle()  # its 5 s have long passed
        elif action is not None and remaining is not None:
            self._start_timer(remaining, action)
        if self._retrieved_while_down and self.state is MachineState.READY_AT_OUTPUT:
            self._retrieved()
        self._retrieved_while_down = False
        self._after_coming_up()
        if self.input_piece is not None:
            # Deferred input (§3.9); a BROKEN machine ignores it, so the referee
            # removes it (`_handle_input` reports it lost) and the input is free.
            piece, self.input_piece = self.input_piece, None
            self._handle_input(piece)

    def _after_coming_up(self) -> None:
        """Type-specific checks when maintenance ends."""


class BaseStation(Machine):
    """Dispenses a base of the prepared colour on the prepared side (§3.3 BS)."""

    type = MachineType.BS

    def __init__(self, host: MachineHost, name: str, team: Team, zone: int):
        super().__init__(host, name, team, zone)
        self.prepared_side: MachineSide | None = None
        self.prepared_color: BaseColor | None = None

    def _accept_prepare(self, params: dict[str, Any]) -> str:
        if params.get("side") is None or params.get("color") is None:
            return "Prepare received for BS without data"
        self.prepared_side = MachineSide(params["side"])
        self.prepared_color = BaseColor(params["color"])
        # An accepted BS prepare starts dispensing at once: no input needed.
        self.inside = self.host.workpieces.make(self.prepared_color, f"{self.name}:inside")
        self.output_side = self.prepared_side
        self._processing(self.rng.between(self.host.config.bs_dispense_time))
        return ""

    def prepared_instruction(self) -> dict[str, Any]:
        if self.prepared_color is None:
            return {}
        return {"side": str(self.prepared_side), "color": str(self.prepared_color)}

    def _clear_preparation(self) -> None:
        self.prepared_side = self.prepared_color = None

    def _start_processing(self) -> str:  # pragma: no cover - a BS never takes input
        return "workpiece at input of a base station"

    def _handle_input(self, piece: Workpiece) -> None:
        # A BS has no processing input; anything put there breaks it like an
        # unprepared machine (§3.7 item 4) unless it is busy dispensing.
        if self.state in (MachineState.PROCESSING, MachineState.BROKEN):
            self.host.workpiece_lost(piece, f"fed into {self.name} while {self.state}")
        else:
            self.input_piece = piece  # `inside` may hold the dispensed base (PROCESSED)
            self.break_down(f"workpiece at input while {self.state}")


class DeliveryStation(Machine):
    """Consumes a product and registers the delivery at the prepared gate (§3.3 DS)."""

    type = MachineType.DS

    def __init__(self, host: MachineHost, name: str, team: Team, zone: int):
        super().__init__(host, name, team, zone)
        self.gate: int | None = None

    def _accept_prepare(self, params: dict[str, Any]) -> str:
        if params.get("gate") is None:
            return "Prepare received for DS without data"
        self.gate = int(params["gate"])  # stored as given, no range check (§3.2.5)
        self._set_state(MachineState.PREPARED)
        return ""

    def prepared_instruction(self) -> dict[str, Any]:
        return {} if self.gate is None else {"gate": self.gate}

    def _clear_preparation(self) -> None:
        self.gate = None

    def _start_processing(self) -> str:
        self._processing(self.rng.between(self.host.config.ds_processing_time))
        return ""

    def _processed(self) -> None:
        # A DS goes from PROCESSED straight to IDLE (§3.3 step 4); the delivery
        # is registered when it finishes (decision; §7.8, §13.4).
        piece, self.inside = self.inside, None
        gate = self.gate if self.gate is not None else 0
        self._set_state(MachineState.PROCESSED)
        if piece is not None:
            piece.where = f"{self.name}:gate-{gate}"
            self.host.delivered(self, piece, gate)
        self._back_to_idle()


class RingStation(Machine):
    """Mounts a ring of one of its two colours; counts slide bases (§3.3 RS, §4)."""

    type = MachineType.RS

    def __init__(
        self,
        host: MachineHost,
        name: str,
        team: Team,
        zone: int,
        colors: tuple[RingColor, RingColor],
        requirements: dict[RingColor, int],
    ):
        super().__init__(host, name, team, zone)
        self.colors = colors
        self._ring_color_strings = tuple(str(color) for color in colors)
        self.requirements = requirements
        self.bases_added = 0
        self.bases_used = 0
        self.ring_color: RingColor | None = None

    @property
    def loaded(self) -> int:
        return self.bases_added - self.bases_used

    def info(self) -> dict[str, Any]:
        return {**super().info(), "ring_colors": [*self._ring_color_strings]}

    def _accept_prepare(self, params: dict[str, Any]) -> str:
        if params.get("ring_color") is None:
            return "Prepare received for RS without data"
        color = RingColor(params["ring_color"])
        if color not in self.colors:
            return f"Prepare received for RS with invalid ring color {color}"
        self.ring_color = color
        self._set_state(MachineState.PREPARED)
        return ""

    def prepared_instruction(self) -> dict[str, Any]:
        return {} if self.ring_color is None else {"ring_color": str(self.ring_color)}

    def _clear_preparation(self) -> None:
        self.ring_color = None

    def _start_processing(self) -> str:
        assert self.ring_color is not None
        needed = self.requirements[self.ring_color]
        if self.loaded < needed:
            return f"insufficient bases ({self.loaded} < {needed})"
        self._processing(self.rng.between(self.host.config.rs_processing_time))
        return ""

    def _finish_processing(self) -> None:
        assert self.ring_color is not None
        self.bases_used += self.requirements[self.ring_color]
        piece = self.inside
        if piece is None:
            return
        if piece.cap is not None or len(piece.rings) >= MAX_RINGS:
            log.debug("%s: no ring mounted on workpiece %d", self.name, piece.id)
            return
        piece.rings.append(self.ring_color)

    def feed_slide(self, piece: Workpiece) -> None:
        """An additional base on the slide (§4.4, §4.5, §7.2): counted in any state."""
        piece.where = f"{self.name}:slide"
        self.bases_added += 1
        if self.loaded <= self.host.config.max_loaded_bases:
            points, reason = additional_base_entry(self.name)
            self.host.award(self.team, points, reason)
        elif self.state not in (MachineState.BROKEN, MachineState.DOWN):
            self.break_down(f"too many additional bases loaded ({self.loaded})")

    def _reset_after_broken(self) -> None:
        self.bases_used = self.bases_added  # loaded bases are voided (§3.8)

    def _after_coming_up(self) -> None:
        if self.loaded > self.host.config.max_loaded_bases and self.state is not (
            MachineState.BROKEN
        ):
            self.break_down(f"too many additional bases loaded ({self.loaded})")


class CapStation(Machine):
    """Buffers a cap from a carrier and mounts it (§3.3 CS, §5); has a shelf."""

    type = MachineType.CS

    def __init__(self, host: MachineHost, name: str, team: Team, zone: int, cap: CapColor):
        super().__init__(host, name, team, zone)
        self.cap_color = cap
        self.buffered_cap: CapColor | None = None
        self.operation: CsOperation | None = None
        self.shelf: dict[ShelfSpot, Workpiece | None] = {}
        self._refill_shelf()

    def _refill_shelf(self) -> None:
        carrier = BaseColor(self.host.config.carrier_base_color)
        self.shelf = {
            spot: self.host.workpieces.make(carrier, f"{self.name}:shelf:{spot}", self.cap_color)
            for spot in list(ShelfSpot)[: self.host.config.shelf_slots]
        }

    def take_from_shelf(self, spot: ShelfSpot) -> Workpiece | None:
        """Take the carrier at `spot`; an empty shelf is refilled (docs/rules.md)."""
        piece = self.shelf.get(spot)
        if piece is None:
            return None
        self.shelf[spot] = None
        if all(slot is None for slot in self.shelf.values()):
            self._refill_shelf()
        return piece

    def _accept_prepare(self, params: dict[str, Any]) -> str:
        if params.get("operation") is None:
            return "Prepare received for CS without data"
        operation = CsOperation(params["operation"])
        if operation is CsOperation.RETRIEVE_CAP and self.buffered_cap is not None:
            return "Prepare received for CS: cannot retrieve while already holding a cap"
        if operation is CsOperation.MOUNT_CAP and self.buffered_cap is None:
            return "Prepare received for CS: cannot mount without cap"
        self.operation = operation
        self._set_state(MachineState.PREPARED)
        return ""

    def prepared_instruction(self) -> dict[str, Any]:
        return {} if self.operation is None else {"operation": str(self.operation)}

    def _clear_preparation(self) -> None:
        self.operation = None

    def _start_processing(self) -> str:
        if self.operation is CsOperation.MOUNT_CAP and self.buffered_cap is None:
            return "cannot mount without cap"  # §3.7 item 6, the safety duplicate
        self._processing(self.rng.between(self.host.config.cs_processing_time))
        return ""

    def _finish_processing(self) -> None:
        piece = self.inside
        if self.operation is CsOperation.RETRIEVE_CAP:
            # The cap comes off and is buffered; the cap-less base leaves on the output.
            self.buffered_cap = piece.cap if piece is not None else None
            if piece is not None:
                piece.cap = None
        elif self.operation is CsOperation.MOUNT_CAP:
            if piece is not None and piece.cap is None:
                piece.cap = self.buffered_cap
            self.buffered_cap = None

    def _reset_after_broken(self) -> None:
        self.buffered_cap = None  # the buffered cap is lost (§3.8)


def build_machine(
    host: MachineHost,
    name: str,
    team: Team,
    zone: int,
    *,
    rs_colors: dict[str, tuple[RingColor, RingColor]],
    requirements: dict[RingColor, int],
) -> Machine:
    """Construct the station for a machine name such as "C-RS2" or "M-CS1"."""
    suffix = name.split("-", 1)[1]
    if suffix == "BS":
        return BaseStation(host, name, team, zone)
    if suffix == "DS":
        return DeliveryStation(host, name, team, zone)
    if suffix.startswith("RS"):
        return RingStation(host, name, team, zone, rs_colors[suffix], requirements)
    if suffix.startswith("CS"):
        config = host.config
        cap = CapColor(config.cs1_cap_color if suffix == "CS1" else config.cs2_cap_color)
        return CapStation(host, name, team, zone, cap)
    raise ValueError(f"unknown machine {name}")
