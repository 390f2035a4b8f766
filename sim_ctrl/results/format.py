"""Plain-text tables for print-results and print-job-info.

Columns are left-aligned and separated by two spaces, numbers right-aligned,
an empty cell prints as "-", so the output reads well and still splits with
`split()` (team and job names contain no spaces). Called by
`sim_ctrl.cli.results`; the tests parse these tables back.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Any

from sim_ctrl.results.standings import GameRow, TeamStanding, ranks

log = logging.getLogger(__name__)

EMPTY = "-"
SEPARATOR = "  "

STANDINGS_HEADER = (
    "rank",
    "team",
    "games",
    "wins",
    "draws",
    "losses",
    "solo",
    "for",
    "against",
    "mean",
    "max",
    "not_counted",
    "faults",
)
GAMES_HEADER = (
    "job",
    "cyan",
    "magenta",
    "score",
    "winner",
    "state",
    "tries",
    "faults",
    "reason",
)
NOT_COUNTED_HEADER = ("job", "state", "tries", "reason")


def table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    """Align `rows` under `header`; numbers right-aligned, None and "" as "-".

    The last column is not padded, so a free-text last column (a reason) may
    hold spaces without breaking the columns before it.
    """
    cells = [[_cell(v) for v in row] for row in rows]
    numeric = [_numeric([row[i] for row in rows]) for i in range(len(header))]
    widths = [max([len(h), *(len(r[i]) for r in cells)]) for i, h in enumerate(header)]
    lines = []
    for row in [list(header), *cells]:
        parts = []
        for i, value in enumerate(row):
            if i == len(row) - 1:
                parts.append(value.rjust(widths[i]) if numeric[i] else value)
            else:
                parts.append(value.rjust(widths[i]) if numeric[i] else value.ljust(widths[i]))
        lines.append(SEPARATOR.join(parts).rstrip())
    return lines


def _numeric(column: Sequence[Any]) -> bool:
    numbers = [v for v in column if v is not None]
    return bool(numbers) and all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in numbers
    )


def _cell(value: Any) -> str:
    if value is None or value == "":
        return EMPTY
    if isinstance(value, float):
        return f"{value:.1f}"
    return str(value)


def standings_table(lines: Sequence[TeamStanding]) -> list[str]:
    rows = [
        (
            rank,
            s.team,
            s.games,
            s.wins,
            s.draws,
            s.losses,
            s.solo,
            s.points_for,
            s.points_against,
            s.mean,
            s.max,
            s.not_counted,
            faults_text(s.faults),
        )
        for rank, s in zip(ranks(lines), lines, strict=True)
    ]
    return table(STANDINGS_HEADER, rows)


def games_table(rows: Sequence[GameRow]) -> list[str]:
    return table(
        GAMES_HEADER,
        [
            (
                g.job,
                g.cyan,
                g.magenta,
                score_text(g),
                g.winner,
                str(g.state),
                f"{g.tries}/{g.max_tries}",
                faults_text(g.faults),
                "" if g.counted else g.last_reason,
            )
            for g in rows
        ],
    )


def not_counted_table(rows: Sequence[GameRow]) -> list[str]:
    return table(
        NOT_COUNTED_HEADER,
        [(g.job, str(g.state), f"{g.tries}/{g.max_tries}", g.last_reason) for g in rows],
    )


def score_text(row: GameRow) -> str:
    """ "120:45", or "120" for a single-team game; "" without a counted result."""
    if row.score is None:
        return ""
    cyan, magenta = row.score
    if not row.magenta:
        return str(cyan)
    if not row.cyan:
        return str(magenta)
    return f"{cyan}:{magenta}"


def faults_text(faults: dict[str, Any]) -> str:
    """{"CRASHED": 2} -> "CRASHED:2"; {"MAGENTA": "TIMEOUT"} -> "MAGENTA:TIMEOUT"."""
    return ",".join(f"{key}:{value}" for key, value in sorted(faults.items()))


def timestamp(seconds: float | None) -> str:
    """Unix seconds as ISO 8601 UTC, "" for None or 0 (never set)."""
    if not seconds:
        return ""
    return datetime.fromtimestamp(seconds, UTC).isoformat(timespec="seconds")
