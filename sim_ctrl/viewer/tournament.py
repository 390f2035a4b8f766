"""The tournament report site of print-results --html DIR.

`write_site` writes DIR/index.html (standings, ratings with intervals, the
top-two verdict, points per game, the plots as SVG files beside it, and
every game with its score and a link to its replay) and DIR/games/<job>.html,
one self-contained replay (`sim_ctrl.viewer.replay`) for each of the first
`replays` counted games in the games' order (--replays; a replay is ~200 KB,
so a tournament of thousands of games does not write gigabytes): the other
games are listed without a link, and the page says so. All links are
relative: the folder can be copied or served as it is. Called by
`sim_ctrl.cli.results` (print-results).
"""

from __future__ import annotations

import html
import logging
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from sim_ctrl.config import HTML_REPLAYS
from sim_ctrl.results.ratings import Ratings
from sim_ctrl.results.standings import Results

log = logging.getLogger(__name__)

_STYLE = """
body { font: 14px/1.4 system-ui, sans-serif; margin: 24px auto; max-width: 1100px; color: #1d2330; }
h1 { margin-bottom: 0; } .sub { color: #666; margin-top: 4px; }
table { border-collapse: collapse; margin: 8px 0 20px; }
th, td { padding: 3px 10px; border-bottom: 1px solid #e0e0e0; text-align: left; }
td.n, th.n { text-align: right; font-variant-numeric: tabular-nums; }
.plots { display: flex; flex-wrap: wrap; gap: 12px; }
.plots img { max-width: 540px; border: 1px solid #ddd; }
.verdict { font-weight: 600; }
"""


def safe_name(job: str) -> str:
    """A file name for a job: `Cup:000007:A-vs-B` -> `Cup_000007_A-vs-B`."""
    return re.sub(r"[^A-Za-z0-9_.+-]", "_", job)


def write_site(
    folder: Path,
    results: Results,
    ratings: Ratings | None,
    summaries: Mapping[str, Mapping[str, Any]],
    report_of: Callable[[str], dict[str, Any] | None],
    replays: int = HTML_REPLAYS,
) -> Path:
    """Write the site into `folder` (created); returns the index page's path.

    Args:
        results: print-results' standings and games.
        ratings: the ratings (None: --no-ratings).
        summaries: report summaries of the counted games, by job name (plots).
        report_of: the full report of a job (for its replay), or None.
        replays: at most this many replays (the first counted games); 0: none.
    """
    from sim_ctrl.results import plots, series
    from sim_ctrl.viewer.replay import replay_html

    folder.mkdir(parents=True, exist_ok=True)
    (folder / "games").mkdir(exist_ok=True)
    teams = results.teams
    figures = {
        "scores": plots.score_distributions(series.team_points(summaries, teams)),
        "points": plots.points_over_time(series.mean_curves(summaries, teams)),
        "orders": plots.order_success(series.order_rates(summaries, teams)),
    }
    if ratings is not None:
        figures["ratings"] = plots.ratings([r.to_dict() for r in ratings.ratings])
        order = [r.team for r in ratings.ratings]
        figures["head-to-head"] = plots.head_to_head(
            order, [h.to_dict() for h in ratings.head_to_head]
        )
    for name, figure in figures.items():
        plots.save(figure, folder / f"{name}.svg")
    links: dict[str, str] = {}
    counted = [row for row in results.games if row.counted]
    for row in counted[: max(0, replays)]:
        report = report_of(row.job)
        if report is None:
            continue
        path = folder / "games" / f"{safe_name(row.job)}.html"
        try:
            path.write_text(replay_html(report, title=row.job), encoding="utf-8")
        except ValueError as error:
            log.warning("no replay of %s: %s", row.job, error)
            continue
        links[row.job] = f"games/{path.name}"
    capped = len(counted) > max(0, replays)
    index = folder / "index.html"
    text = _index(results, ratings, list(figures), links, replays if capped else None)
    index.write_text(text, encoding="utf-8")
    return index


def _table(header: list[str], rows: list[list[Any]], numeric: set[int]) -> str:
    def cell(i: int, value: Any, tag: str) -> str:
        text = (
            value if isinstance(value, _Raw) else html.escape("" if value is None else str(value))
        )
        return f"<{tag}{' class=n' if i in numeric else ''}>{text}</{tag}>"

    head = "".join(cell(i, h, "th") for i, h in enumerate(header))
    body = "".join(
        "<tr>" + "".join(cell(i, v, "td") for i, v in enumerate(row)) + "</tr>" for row in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


class _Raw(str):
    """Markup put into a table cell as it is."""


def _index(
    results: Results,
    ratings: Ratings | None,
    plot_names: list[str],
    replays: dict[str, str],
    cap: int | None,
) -> str:
    from sim_ctrl.results.format import score_text

    parts = [
        f"<h1>{html.escape(results.tournament)}</h1>",
        f'<p class="sub">{len(results.games)} jobs, '
        f"{sum(g.counted for g in results.games)} counted</p>",
        "<h2>Standings</h2>",
        _table(
            ["rank", "team", "games", "wins", "draws", "losses", "for", "against", "mean", "max"],
            [
                [k, s.team, s.games, s.wins, s.draws, s.losses, s.points_for, s.points_against,
                 None if s.mean is None else f"{s.mean:.1f}", s.max]
                for k, s in enumerate(results.standings, start=1)
            ],
            {0, 2, 3, 4, 5, 6, 7, 8, 9},
        ),
    ]  # fmt: skip
    if ratings is not None and ratings.ratings:
        parts += [
            "<h2>Ratings</h2>",
            f"<p>Davidson model (Bradley–Terry with draws), Elo scale; 95 % bootstrap "
            f"intervals over {ratings.samples} resamples of {ratings.games} games.</p>",
            _table(
                ["rank", "team", "rating", "95 % interval", "ranks", "games"],
                [
                    [r.rank, r.team, f"{r.rating:.0f}",
                     f"{r.interval.low:.0f} – {r.interval.high:.0f}",
                     f"{r.rank_range[0]}–{r.rank_range[1]}", r.games]
                    for r in ratings.ratings
                ],
                {0, 2, 5},
            ),
        ]  # fmt: skip
        if ratings.top_two:
            top = ratings.top_two
            verdict = "told apart" if top["told_apart"] else "not told apart"
            parts.append(
                f'<p class="verdict">Top two: {html.escape(top["leader"])} ahead of '
                f"{html.escape(top['second'])} in {top['ahead']:.1%} of resamples — "
                f"{verdict} at the 95 % level.</p>"
            )
        parts.append(
            _table(
                ["team", "games", "points per game", "sd", "95 % interval"],
                [
                    [p.team, p.games, f"{p.mean:.1f}", "" if p.sd is None else f"{p.sd:.1f}",
                     "" if p.interval is None else f"{p.interval.low:.1f} – {p.interval.high:.1f}"]
                    for p in ratings.points
                ],
                {1, 2, 3},
            )
        )  # fmt: skip
    parts.append("<h2>Plots</h2><div class=plots>")
    parts += [f'<img src="{name}.svg" alt="{name}">' for name in plot_names]
    parts.append("</div><h2>Games</h2>")
    if cap is not None:
        counted = sum(g.counted for g in results.games)
        parts.append(
            f'<p class="replays">Replays of the first {cap} of {counted} counted games '
            f"(print-results --replays {cap}); the other games are listed without one "
            "(sim-ctrl view --job NAME writes any game's replay).</p>"
        )
    rows = []
    for g in results.games:
        link = replays.get(g.job)
        name = _Raw(f'<a href="{html.escape(link)}">{html.escape(g.job)}</a>') if link else g.job
        rows.append([name, g.cyan, g.magenta, score_text(g), g.winner, str(g.state)])
    parts.append(
        _table(["game (replay)", "cyan", "magenta", "score", "winner", "state"], rows, set())
    )
    body = "\n".join(parts)
    title = html.escape(f"{results.tournament}: results")
    return (
        f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{title}</title>'
        f"<style>{_STYLE}</style></head><body>\n{body}\n</body></html>\n"
    )
