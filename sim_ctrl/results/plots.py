"""Plots of tournament results: functions from plain data to a matplotlib Figure.

Each function takes plain Python data (lists, dicts; see `sim_ctrl.results.series`
for how print-results' data becomes it) and returns a new
`matplotlib.figure.Figure`, never touching pyplot's global state (STYLE: plots
are functions returning a Figure), so plot-results saves them with
`save(figure, path)` (PNG, SVG or PDF by the file name) and tests inspect
their axes. Rendering uses the Agg family of canvases: no display is needed.

Called by `sim_ctrl.cli.plots` (plot-results, get-delivery-times --plot) and
`sim_ctrl.viewer.tournament` (print-results --html).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

FORMATS = ("png", "svg", "pdf")
"""File types `save` writes, by the path's suffix."""
COLOURS = {"CYAN": "#00a0b0", "MAGENTA": "#c0208a"}
COMPLEXITIES = ("C0", "C1", "C2", "C3")
DPI = 110


def save(figure: Figure, path: Path) -> Path:
    """Write `figure` to `path` as PNG, SVG or PDF (by the suffix).

    Raises:
        ValueError: another suffix (the message lists the accepted ones).
    """
    suffix = path.suffix.lower().lstrip(".")
    if suffix not in FORMATS:
        raise ValueError(f"cannot tell the format of {path}: name it .png, .svg or .pdf")
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, format=suffix, dpi=DPI, bbox_inches="tight")
    return path


def _figure(width: float = 7.0, height: float = 4.0) -> tuple[Figure, Any]:
    figure = Figure(figsize=(width, height), layout="constrained")
    return figure, figure.add_subplot()


def _empty(ax: Any, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="grey")
    ax.set_xticks([])
    ax.set_yticks([])


def score_distributions(points: Mapping[str, Sequence[float]], title: str = "") -> Figure:
    """Box plot of each team's total points per game, with every game as a dot.

    Args:
        points: team -> its points in each counted game (teams in display order).
    """
    figure, ax = _figure(max(5.0, 1.2 * len(points) + 2), 4.0)
    teams = [team for team, values in points.items() if len(values)]
    if not teams:
        _empty(ax, "no counted games")
        return figure
    data = [list(points[team]) for team in teams]
    ax.boxplot(data, tick_labels=teams, showmeans=True, widths=0.5)
    for index, values in enumerate(data, start=1):
        jitter = [index + 0.18 * ((k * 0.618) % 1 - 0.5) for k in range(len(values))]
        ax.scatter(jitter, values, s=10, alpha=0.45, color="#4060a0", zorder=3)
    ax.set_ylabel("total points per game")
    ax.set_title(title or "score distribution per team")
    ax.grid(axis="y", alpha=0.3)
    return figure


def ratings(rows: Sequence[Mapping[str, Any]], title: str = "") -> Figure:
    """Each team's rating with its 95 % interval, best at the top.

    Args:
        rows: `TeamRating.to_dict()`s (team, rating, interval [low, high]), best first.
    """
    figure, ax = _figure(7.0, max(2.5, 0.45 * len(rows) + 1.2))
    if not rows:
        _empty(ax, "no head-to-head games to rate")
        return figure
    ordered = list(reversed(rows))
    ys = range(len(ordered))
    values = [r["rating"] for r in ordered]
    low = [r["rating"] - r["interval"][0] for r in ordered]
    high = [r["interval"][1] - r["rating"] for r in ordered]
    ax.errorbar(values, ys, xerr=[low, high], fmt="o", color="#204080", capsize=4)
    ax.set_yticks(list(ys), [r["team"] for r in ordered])
    ax.axvline(1500, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("rating (Elo scale) with 95 % bootstrap interval")
    ax.set_title(title or "ratings")
    ax.grid(axis="x", alpha=0.3)
    return figure


def head_to_head(
    teams: Sequence[str], records: Sequence[Mapping[str, Any]], title: str = ""
) -> Figure:
    """Heat map of the share of points won (wins + draws/2) of each row team
    against each column team, with W-D-L in each cell.

    Args:
        teams: row and column order.
        records: `HeadToHead.to_dict()`s (team, opponent, games, wins, draws, losses).
    """
    import numpy as np

    n = len(teams)
    figure, ax = _figure(max(4.0, 0.9 * n + 2.5), max(3.5, 0.8 * n + 1.5))
    if not n:
        _empty(ax, "no head-to-head games")
        return figure
    index = {team: i for i, team in enumerate(teams)}
    share = np.full((n, n), np.nan)
    labels: dict[tuple[int, int], str] = {}
    for r in records:
        if r["team"] in index and r["opponent"] in index and r["games"]:
            i, j = index[r["team"]], index[r["opponent"]]
            share[i, j] = (r["wins"] + 0.5 * r["draws"]) / r["games"]
            labels[(i, j)] = f"{r['wins']}-{r['draws']}-{r['losses']}"
    image = ax.imshow(share, cmap="RdYlGn", vmin=0.0, vmax=1.0)
    for (i, j), text in labels.items():
        ax.text(j, i, text, ha="center", va="center", fontsize=8)
    ax.set_xticks(range(n), teams, rotation=30, ha="right")
    ax.set_yticks(range(n), teams)
    ax.set_xlabel("opponent")
    ax.set_ylabel("team")
    figure.colorbar(image, ax=ax, label="share of points won (win 1, draw ½)")
    ax.set_title(title or "head to head (wins-draws-losses)")
    return figure


def points_over_time(
    curves: Mapping[str, Sequence[tuple[float, float]]],
    *,
    end: float | None = None,
    title: str = "",
    entries: Mapping[str, Sequence[tuple[float, int, str]]] | None = None,
) -> Figure:
    """Cumulative points over game time, one step line per curve.

    Args:
        curves: label -> [(game time, cumulative points), ...] in time order
            (one game: a curve per colour; averaged: a mean curve per team).
        end: game time the axis ends at (default: 900 s or the last time in `curves`).
        entries: label -> [(game time, points, reason)] to mark each point entry.
    """
    figure, ax = _figure(8.0, 4.2)
    if not curves:
        _empty(ax, "no points")
        return figure
    if end is None:
        end = max([900.0, *(t for curve in curves.values() for t, _ in curve)])
    palette = [
        "#00a0b0",
        "#c0208a",
        "#e08000",
        "#4060a0",
        "#40a040",
        "#a04040",
        "#8060c0",
        "#606060",
    ]
    for k, (label, curve) in enumerate(curves.items()):
        colour = COLOURS.get(label.split()[0], palette[k % len(palette)])
        times = [0.0, *(t for t, _ in curve), end]
        values = [0.0, *(v for _, v in curve)]
        values.append(values[-1])
        ax.step(times, values, where="post", label=label, color=colour, lw=1.8)
        for t, points, _ in (entries or {}).get(label, []):
            ax.plot(
                [t], [_value_at(curve, t)], marker="o" if points > 0 else "x", ms=3.5, color=colour
            )
    ax.set_xlim(0, end)
    ax.set_xlabel("game time (s)")
    ax.set_ylabel("points")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title(title or "points over game time")
    return figure


def _value_at(curve: Sequence[tuple[float, float]], t: float) -> float:
    value = 0.0
    for time, v in curve:
        if time > t:
            break
        value = v
    return value


def order_success(rates: Mapping[str, Mapping[str, tuple[int, int]]], title: str = "") -> Figure:
    """Grouped bars: per team and product complexity, the share of requested
    products delivered in their window (the bar) out of those requested.

    Args:
        rates: team -> complexity -> (delivered in window, requested).
    """
    import numpy as np

    figure, ax = _figure(max(6.0, 1.6 * len(rates) + 2), 4.0)
    if not rates:
        _empty(ax, "no counted games")
        return figure
    teams = list(rates)
    width = 0.8 / len(COMPLEXITIES)
    colours = ("#9a9a9a", "#4a90d9", "#e0a030", "#c04040")
    x = np.arange(len(teams))
    for k, complexity in enumerate(COMPLEXITIES):
        shares, labels = [], []
        for team in teams:
            done, asked = rates[team].get(complexity, (0, 0))
            shares.append(done / asked if asked else 0.0)
            labels.append(f"{done}/{asked}" if asked else "")
        bars = ax.bar(x + (k - 1.5) * width, shares, width, label=complexity, color=colours[k])
        ax.bar_label(bars, labels, fontsize=6, rotation=90, padding=2)
    ax.set_xticks(x, teams)
    ax.set_ylim(0, 1.4)  # room for the legend above a full bar and its label
    ax.set_yticks(np.linspace(0.0, 1.0, 6))
    ax.set_ylabel("delivered in window / requested")
    ax.legend(title="complexity", fontsize=8, ncols=4, loc="upper right")
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(title or "order success by product complexity")
    return figure


def delivery_times(rows: Sequence[Mapping[str, Any]], title: str = "") -> Figure:
    """Every delivery's game time against its order's delivery window, per complexity.

    Args:
        rows: `sim_ctrl.results.deliveries.DeliveryRow.to_dict()`s.
    """
    figure, ax = _figure(8.0, 4.2)
    if not rows:
        _empty(ax, "no deliveries")
        return figure
    markers = {"in-window": "o", "late": "s"}
    levels = {c: k for k, c in enumerate(COMPLEXITIES)}
    for k, row in enumerate(rows):
        y = levels.get(row.get("complexity") or "", len(COMPLEXITIES)) + 0.3 * (
            (k * 0.618) % 1 - 0.5
        )
        window = row.get("window")
        if window:
            ax.plot(window, [y, y], color="#cccccc", lw=3, solid_capstyle="butt", zorder=1)
        colour = COLOURS.get(row.get("colour", ""), "#404040")
        ax.scatter(
            [row["game_time"]],
            [y],
            marker=markers.get(row["outcome"], "x"),
            color=colour,
            s=22,
            zorder=3,
        )
    ax.set_yticks(range(len(COMPLEXITIES) + 1), [*COMPLEXITIES, "none"])
    ax.set_xlabel("game time of the delivery (s); grey: the order's window")
    ax.set_ylabel("product complexity")
    ax.grid(axis="x", alpha=0.3)
    handles = [
        ax.scatter([], [], marker="o", color="#404040", label="in window"),
        ax.scatter([], [], marker="s", color="#404040", label="late"),
        ax.scatter([], [], marker="x", color="#404040", label="other outcome"),
        *(
            ax.scatter([], [], marker="o", color=c, label=team.lower())
            for team, c in COLOURS.items()
        ),
    ]
    ax.legend(handles=handles, fontsize=8, loc="upper left")
    ax.set_title(title or "delivery times")
    return figure
