"""Tournament results: standings, game rows and report checks (print-results).

`standings` holds the pure functions over jobs and reports and the one
loader that reads a store (`tournament_results`); `format` turns them into
plain-text tables. Called by `sim_ctrl.cli.results`.
"""

from sim_ctrl.results.standings import (
    GameRow,
    Requeued,
    Results,
    TeamStanding,
    collect,
    game_rows,
    invalid_reports,
    report_problems,
    result_problem,
    standings,
    summary,
    tournament_results,
)

__all__ = [
    "GameRow",
    "Requeued",
    "Results",
    "TeamStanding",
    "collect",
    "game_rows",
    "invalid_reports",
    "report_problems",
    "result_problem",
    "standings",
    "summary",
    "tournament_results",
]
