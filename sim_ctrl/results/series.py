"""Plain data for the plots, from report summaries (`sim_ctrl.store.summary`).

Each function reads summaries by job name (what `JobStore.summaries`
returns, or `summarize(report)` of one report file) and returns lists and
dicts that `sim_ctrl.results.plots` draws. Only counted games should be
passed in (`counted_summaries`). Called by `sim_ctrl.cli.plots` and
`sim_ctrl.viewer.tournament`.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Mapping
from typing import Any

COLOURS = ("CYAN", "MAGENTA")
SCORED = ("in-window",)
"""Delivery outcomes that count as an order served in its window."""


def counted_summaries(
    summaries: Mapping[str, Mapping[str, Any]], counted: Iterable[str]
) -> dict[str, Mapping[str, Any]]:
    """The summaries of the `counted` job names (print-results' counted games), in name order."""
    wanted = set(counted)
    return {name: summaries[name] for name in sorted(summaries) if name in wanted}


def curve(summary: Mapping[str, Any], colour: int) -> list[tuple[float, float]]:
    """[(game time, cumulative points)] of one colour (0 cyan, 1 magenta) in one game."""
    total, out = 0.0, []
    for t, who, points, _ in summary.get("points", []):
        if who == colour:
            total += points
            out.append((float(t), total))
    return out


def game_curves(summary: Mapping[str, Any]) -> dict[str, list[tuple[float, float]]]:
    """One game's curves, labelled "CYAN <team>" / "MAGENTA <team>" (present teams only)."""
    teams = summary.get("teams", ["", ""])
    return {
        f"{COLOURS[i]} {teams[i]}": curve(summary, i) for i in (0, 1) if i < len(teams) and teams[i]
    }


def game_entries(summary: Mapping[str, Any]) -> dict[str, list[tuple[float, int, str]]]:
    """Each point entry of one game, labelled as `game_curves`."""
    teams = summary.get("teams", ["", ""])
    out: dict[str, list[tuple[float, int, str]]] = defaultdict(list)
    for t, who, points, reason in summary.get("points", []):
        if who < len(teams) and teams[who]:
            out[f"{COLOURS[who]} {teams[who]}"].append((float(t), int(points), str(reason)))
    return dict(out)


def mean_curves(
    summaries: Mapping[str, Mapping[str, Any]],
    teams: Iterable[str] | None = None,
    *,
    end: float | None = None,
    step: float = 5.0,
) -> dict[str, list[tuple[float, float]]]:
    """Each team's mean cumulative points over its games, on a grid of `step` game
    seconds up to `end` (default: the latest game end, overtime included)."""
    import numpy as np

    if end is None:
        end = max(
            (float(s.get("game-time-end") or 900.0) for s in summaries.values()), default=900.0
        )
    grid = np.arange(0.0, end + step / 2, step)
    sums: dict[str, np.ndarray] = {}
    games: dict[str, int] = defaultdict(int)
    wanted = None if teams is None else set(teams)
    for summary in summaries.values():
        names = summary.get("teams", ["", ""])
        for colour in (0, 1):
            team = names[colour] if colour < len(names) else ""
            if not team or (wanted is not None and team not in wanted):
                continue
            own = curve(summary, colour)
            times = np.array([t for t, _ in own])
            values = np.array([0.0, *(v for _, v in own)])
            sums.setdefault(team, np.zeros_like(grid))
            sums[team] += values[np.searchsorted(times, grid, side="right")]
            games[team] += 1
    order = sorted(sums) if teams is None else [t for t in teams if t in sums]
    return {
        f"{team} (mean of {games[team]})": list(
            zip(grid.tolist(), (sums[team] / games[team]).tolist(), strict=True)
        )
        for team in order
    }


def team_points(
    summaries: Mapping[str, Mapping[str, Any]], teams: Iterable[str] | None = None
) -> dict[str, list[int]]:
    """Each team's total points per game (solo games too), teams sorted or in `teams` order."""
    out: dict[str, list[int]] = defaultdict(list)
    for summary in summaries.values():
        names = summary.get("teams", ["", ""])
        totals = summary.get("total-points", [0, 0])
        for colour in (0, 1):
            if colour < len(names) and names[colour]:
                out[names[colour]].append(int(totals[colour]))
    order = sorted(out) if teams is None else [t for t in teams if t in out]
    return {team: out[team] for team in order}


def order_rates(
    summaries: Mapping[str, Mapping[str, Any]], teams: Iterable[str] | None = None
) -> dict[str, dict[str, tuple[int, int]]]:
    """team -> complexity -> (products delivered in their window, products requested),
    over the team's games (every order is requested of both teams)."""
    done: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    asked: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    for summary in summaries.values():
        names = summary.get("teams", ["", ""])
        for colour in (0, 1):
            team = names[colour] if colour < len(names) else ""
            if not team:
                continue
            for order in summary.get("orders", []):
                asked[team][order["complexity"]] += int(order["quantity"])
            for delivery in summary.get("deliveries", []):
                ours = delivery["team"] == COLOURS[colour]
                if ours and delivery["outcome"] in SCORED and delivery.get("complexity"):
                    done[team][delivery["complexity"]] += 1
    order = sorted(asked) if teams is None else [t for t in teams if t in asked]
    return {
        team: {c: (done[team][c], asked[team][c]) for c in sorted(asked[team])} for team in order
    }
