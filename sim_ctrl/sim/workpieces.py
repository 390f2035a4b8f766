"""Workpieces: every base, ring and cap on the field is a tracked object.

The referee box of 2016 tracked no workpiece identity (rules §8.1); our
simulator does, so a delivery is matched from the composition of the very
piece the delivery station consumed. Machines and robots move `Workpiece`
objects between places; `where` always says where a piece is (for the
report's event log and the viewer).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sim_ctrl.protocol.vocabulary import BaseColor, CapColor, RingColor

MAX_RINGS = 3


@dataclass
class Workpiece:
    id: int
    base_color: BaseColor
    rings: list[RingColor] = field(default_factory=list)
    cap: CapColor | None = None
    where: str = ""
    """A place such as "C-BS:output", "robot:C-R1", "C-CS1:shelf:LEFT", "C-RS1:inside"."""

    def describe(self) -> dict[str, object]:
        return {
            "id": self.id,
            "base_color": str(self.base_color),
            "ring_colors": [str(ring) for ring in self.rings],
            "cap_color": str(self.cap) if self.cap is not None else None,
            "where": self.where,
        }


class WorkpieceFactory:
    """Hands out workpieces with game-unique ids."""

    def __init__(self) -> None:
        self._next_id = 1
        self.created: list[Workpiece] = []

    def make(self, base: BaseColor, where: str, cap: CapColor | None = None) -> Workpiece:
        piece = Workpiece(self._next_id, base, cap=cap, where=where)
        self._next_id += 1
        self.created.append(piece)
        return piece
