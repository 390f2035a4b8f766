"""Reports of a small tournament played with run-sim-jobs, for tests that play
the same seeds two ways and compare (tests/test_local_fork.py: forked and
exec'd processes; test_backend_local_placement.py: placed and unplaced)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.jobs.tournament import create_tournament
from sim_ctrl.runner.backends.base import Backend
from sim_ctrl.runner.controller import RunOptions, run_sim_jobs
from sim_ctrl.store.base import open_store


def tournament_reports(
    db: Path,
    templates: Path,
    tournament: str,
    teams: tuple[str, str],
    seed: int,
    make_backend: Callable[[], Backend],
) -> dict[str, Any]:
    """Play one iteration of `teams` (two games, each team once per colour) with
    `--parallel 2` on `make_backend`'s backends, in a new SQLite store at `db`; its
    reports without what the wall clock decides (start and end time, the wall
    seconds spent waiting for each agent)."""
    url = f"sqlite:///{db}"
    renderer = TemplateRenderer(templates)
    store = open_store(url)
    create_tournament(store, renderer, tournament, list(teams), 1, seed=seed)
    store.close()
    summary = run_sim_jobs(
        url, renderer, make_backend, RunOptions(tournament=tournament, parallel=2, worker="w")
    )
    assert [o.result for o in summary.outcomes] == ["completed", "completed"]
    store = open_store(url)
    try:
        found = store.reports(tournament)
    finally:
        store.close()
    for report in found.values():
        report.pop("start-time")
        report.pop("end-time")
        for agent in report["agents"].values():
            agent["wait_budget"].pop("used")  # wall seconds spent waiting for the agent
    return found
