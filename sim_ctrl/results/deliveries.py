"""Delivery times (get-delivery-times): every delivery of a set of games as rows.

A row is one product brought to a delivery station: the job, the team and
its colour, the order it was matched to, the order's product complexity and
delivery window, the game time of the delivery, the outcome (in-window,
late, wrong-gate, ...) and the points it scored. `delivery_rows` reads
report summaries (`sim_ctrl.store.summary`); `as_csv` and `as_table` print
them. Called by `sim_ctrl.cli.plots`.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

COLOURS = ("CYAN", "MAGENTA")
HEADER = (
    "job",
    "team",
    "colour",
    "order",
    "complexity",
    "window_start",
    "window_end",
    "game_time",
    "outcome",
    "points",
)


@dataclass(frozen=True)
class DeliveryRow:
    job: str
    team: str
    colour: str
    order: int | None
    """The order the delivery was matched to (None: none matched)."""
    complexity: str | None
    window: tuple[float, float] | None
    """The order's delivery period, game seconds."""
    game_time: float
    outcome: str
    points: int

    def cells(self) -> tuple[Any, ...]:
        start, end = self.window if self.window else (None, None)
        return (
            self.job,
            self.team,
            self.colour,
            self.order,
            self.complexity,
            start,
            end,
            round(self.game_time, 3),
            self.outcome,
            self.points,
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "job": self.job,
            "team": self.team,
            "colour": self.colour,
            "order": self.order,
            "complexity": self.complexity,
            "window": None if self.window is None else list(self.window),
            "game_time": round(self.game_time, 3),
            "outcome": self.outcome,
            "points": self.points,
        }


def delivery_rows(
    summaries: Mapping[str, Mapping[str, Any]], teams: Sequence[str] | None = None
) -> list[DeliveryRow]:
    """Every delivery in `summaries` (by job name), by job then game time;
    only deliveries of `teams` when given."""
    rows = []
    for job in sorted(summaries):
        summary = summaries[job]
        names = summary.get("teams", ["", ""])
        for d in summary.get("deliveries", []):
            colour = d["team"]
            team = names[COLOURS.index(colour)] if colour in COLOURS else ""
            if teams is not None and team not in teams:
                continue
            window = d.get("window")
            rows.append(
                DeliveryRow(
                    job=job,
                    team=team,
                    colour=colour,
                    order=d.get("order"),
                    complexity=d.get("complexity"),
                    window=(float(window[0]), float(window[1])) if window else None,
                    game_time=float(d["t"]),
                    outcome=str(d["outcome"]),
                    points=int(d["points"]),
                )
            )
    return sorted(rows, key=lambda r: (r.job, r.game_time))


def as_csv(rows: Sequence[DeliveryRow]) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(HEADER)
    for row in rows:
        writer.writerow(["" if v is None else v for v in row.cells()])
    return out.getvalue()


def as_table(rows: Sequence[DeliveryRow]) -> list[str]:
    from sim_ctrl.results.format import table

    return table(HEADER, [row.cells() for row in rows])
