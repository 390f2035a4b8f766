"""The small summary of a game report that each store keeps beside the report.

A whole report is a quarter of a megabyte (event log, navgraph, rules);
print-results, plot-results and get-delivery-times need a few hundred bytes
of it. `summarize(report)` extracts those once, when the job completes
(`JobStore.complete`), and `JobStore.summaries(tournament)` returns them, so
reading 2,000 games means reading 2,000 small documents (for jobs completed
before summaries existed, the store computes and stores them on first read).

The summary keeps the report's own field names and values for everything
`sim_ctrl.results.standings.result_problem` checks (seed, teams,
total-points, game-points, winner, overtime, agents, and a store's
`UNREADABLE_REPORT` mark), copied as they are, so a broken report gives a
summary with the same problem. The derived fields
(points, deliveries, orders) are computed defensively: a report too broken
to derive them from simply lacks them. Never raises.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

from sim_ctrl.store.records import UNREADABLE_REPORT

log = logging.getLogger(__name__)

SUMMARY_VERSION = 1
"""`summary-version` of the layout below; a store recomputes older summaries."""

COPIED = ("seed", "teams", "total-points", "game-points", "winner", "overtime", "game-time-end")
"""Report fields copied into the summary unchanged."""

COLOURS = ("CYAN", "MAGENTA")
DETAILS = ("points", "orders", "deliveries")
"""The per-entry fields, left out of `JobStore.summaries(..., brief=True)`."""
BRIEF = ("summary-version", *COPIED, UNREADABLE_REPORT, "agents", "not-an-object")
"""Every other field a summary may have (what `brief=True` gives)."""


def summarize(report: Any) -> dict[str, Any]:
    """The summary of `report` (any value; a non-object gives a near-empty summary).

    Fields: `summary-version`; the `COPIED` fields; `agents` ({colour: {agent,
    status}}); `points` ([[game time, colour index, points, reason kind], ...]
    in report order); `deliveries` ([{t, team, order, complexity, outcome,
    points, window}], window = the order's delivery period); `orders`
    ([{id, complexity, quantity, window}]).
    """
    summary: dict[str, Any] = {"summary-version": SUMMARY_VERSION}
    if not isinstance(report, Mapping):
        summary["not-an-object"] = type(report).__name__
        return summary
    for key in (*COPIED, UNREADABLE_REPORT):
        if key in report:
            summary[key] = report[key]
    agents = report.get("agents")
    if isinstance(agents, Mapping):
        summary["agents"] = {
            colour: (
                {"agent": agent.get("agent"), "status": agent.get("status")}
                if isinstance(agent, Mapping)
                else agent
            )
            for colour, agent in agents.items()
        }
    elif "agents" in report:
        summary["agents"] = agents
    for key, derive in (("points", _points), ("orders", _orders), ("deliveries", _deliveries)):
        try:
            summary[key] = derive(report)
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as error:
            log.debug("report summary without %s: %s", key, error)
    return summary


def is_current(summary: Any) -> bool:
    """True when `summary` has this version's layout (else the store recomputes it)."""
    return isinstance(summary, Mapping) and summary.get("summary-version") == SUMMARY_VERSION


def _points(report: Mapping[str, Any]) -> list[list[Any]]:
    from sim_ctrl.sim.scoring import reason_kind

    return [
        [
            float(entry["game-time"]),
            COLOURS.index(entry["team"]),
            int(entry["points"]),
            reason_kind(str(entry["reason"])),
        ]
        for entry in report["points"]
    ]


def _orders(report: Mapping[str, Any]) -> list[dict[str, Any]]:
    return [
        {
            "id": int(order["id"]),
            "complexity": str(order["complexity"]),
            "quantity": int(order["quantity-requested"]),
            "window": [float(v) for v in order["delivery-period"]],
        }
        for order in report["orders"]
    ]


def _deliveries(report: Mapping[str, Any]) -> list[dict[str, Any]]:
    orders = {order["id"]: order for order in _orders(report)}
    result = []
    for delivery in report["deliveries"]:
        order = orders.get(delivery.get("order"))
        result.append(
            {
                "t": float(delivery["game-time"]),
                "team": str(delivery["team"]),
                "order": delivery.get("order"),
                "complexity": order["complexity"] if order else None,
                "outcome": str(delivery["outcome"]),
                "points": int(delivery["points"]),
                "window": order["window"] if order else None,
            }
        )
    return result
