"""Creating jobs: single games, tournament schedules, and re-rendering
pending jobs after a template change (README.md).

Called by the create-sim-job, create-tournament and update-jobs commands
(`sim_ctrl.cli.create`). Every function renders and checks everything first
(the parameter document of each game and every manifest, validated against
the Kubernetes schemas) and only then touches the store: a tournament is
stored whole or not at all, and a bad input stores nothing.

Seeds: each game records a game seed (field, orders and every chance in the
simulator). The two colour assignments of a pairing in one iteration share
a seed, so both teams face the same field and orders once with each colour.
"""

from __future__ import annotations

import copy
import difflib
import itertools
import logging
import math
import random
import re
from collections.abc import Sequence
from dataclasses import dataclass

import yaml

from sim_ctrl.config import JOB_NAME_DIGITS
from sim_ctrl.errors import (
    DuplicateTournamentError,
    PermanentError,
    TemplateError,
    UnknownTeamError,
)
from sim_ctrl.jobs.model import Job, JobParams, JobState, job_name
from sim_ctrl.jobs.render import NO_TEAM, PARAMETER_TEMPLATE, TemplateRenderer
from sim_ctrl.store.base import DuplicateJobError, JobStore

log = logging.getLogger(__name__)

GAME_SEED_MAX = 2**31 - 1
"""Game seeds are drawn from 1..2^31-1: positive, and a 32-bit int for any tool."""
TOURNAMENT_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")
"""Tournament names start job names (T:000001:A-vs-B): no ':' or '/', no spaces."""
CHECK_NAMESPACE = "sim-check"
"""The namespace manifests are rendered with when checked before storing
(the controller renders them again with the real one at run time)."""


class JobInputError(PermanentError):
    """A bad tournament name, team list or iteration count."""


@dataclass(frozen=True)
class Game:
    """One game of a schedule."""

    iteration: int
    """1-based round of the tournament."""
    cyan: str
    magenta: str
    seed: int
    """The game seed, shared with the same pairing's other colour order."""


def check_tournament_name(name: str) -> None:
    """Raise JobInputError unless `name` can start a job name."""
    if not TOURNAMENT_NAME.fullmatch(name or ""):
        raise JobInputError(
            f"bad tournament name {name!r}: use letters, digits, '_', '.', '+', '-' "
            "(it starts every job name, T:000001:A-vs-B)"
        )


def draw_seed(rng: random.Random) -> int:
    return rng.randint(1, GAME_SEED_MAX)


def schedule(
    teams: Sequence[str],
    iterations: int,
    shuffle: bool = False,
    rng: random.Random | None = None,
) -> list[Game]:
    """Every ordered pair of distinct teams (each pairing with both colours),
    `iterations` times (README.md): n·(n-1)·iterations games.

    Per iteration, each unordered pair gets one seed from `rng` (all drawn
    first, in team order, so --shuffle does not change the seeds);
    with `shuffle` the games within each iteration are put in random order,
    and iterations still run one after the other.

    Raises:
        JobInputError: fewer than two teams, a team listed twice, iterations < 1.
    """
    rng = rng if rng is not None else random.Random()
    teams = list(teams)
    if len(teams) < 2:
        raise JobInputError(
            "a tournament needs at least two teams (for a single-team game use create-sim-job)"
        )
    twice = sorted({team for team in teams if teams.count(team) > 1})
    if twice:
        raise JobInputError(f"team(s) listed more than once: {', '.join(twice)}")
    if iterations < 1:
        raise JobInputError(f"iterations must be at least 1, not {iterations}")
    pairs = list(itertools.combinations(teams, 2))
    round_seeds = [{frozenset(pair): draw_seed(rng) for pair in pairs} for _ in range(iterations)]
    games: list[Game] = []
    for iteration, seeds in enumerate(round_seeds, start=1):
        round_games = [
            Game(iteration, cyan, magenta, seeds[frozenset((cyan, magenta))])
            for cyan, magenta in itertools.permutations(teams, 2)
        ]
        if shuffle:
            rng.shuffle(round_games)
        games += round_games
    return games


def estimate_duration(games: int, minutes_per_game: float, concurrent: int) -> float:
    """Wall minutes to play `games` games, `concurrent` at a time."""
    if minutes_per_game <= 0 or concurrent < 1:
        raise ValueError("minutes per game must be > 0 and concurrent games >= 1")
    return math.ceil(games / concurrent) * minutes_per_game


# ---- creating jobs ---------------------------------------------------------------
def create_sim_job(
    store: JobStore,
    renderer: TemplateRenderer,
    tournament: str,
    team_cyan: str,
    team_magenta: str = NO_TEAM,
    *,
    seed: int | None = None,
    dry_run: bool = False,
    template: str = PARAMETER_TEMPLATE,
) -> Job:
    """Create one game job of `tournament` (README.md); an existing
    tournament gets one more job, numbered after its last.

    Args:
        team_magenta: "none" (or "") for a single-team game.
        seed: the game seed; random when None.
        dry_run: render and check, store nothing (the job's number is a guess).

    Returns:
        The job (stored unless dry_run).

    Raises:
        JobInputError, UnknownTeamError, TemplateError: nothing was stored.
        StoreError: the store failed.
    """
    check_tournament_name(tournament)
    magenta = team_magenta or NO_TEAM
    game_seed = seed if seed is not None else draw_seed(random.Random())
    params = _render_checked(renderer, tournament, team_cyan, magenta, template, game_seed)
    magenta_field = "" if magenta == NO_TEAM else magenta
    if dry_run:
        number = _next_number_guess(store, tournament)
    else:
        number = store.reserve_numbers(tournament, 1)
    job = Job(
        name=job_name(tournament, number, team_cyan, magenta_field, JOB_NAME_DIGITS),
        tournament=tournament,
        team_cyan=team_cyan,
        team_magenta=magenta_field,
        seed=game_seed,
        params=params,
        template=template,
    )
    if not dry_run:
        _add(store, [job])
        log.info("created job %s", job.name)
    return job


def create_tournament(
    store: JobStore,
    renderer: TemplateRenderer,
    name: str,
    teams: Sequence[str],
    iterations: int,
    *,
    shuffle: bool = False,
    seed: int | None = None,
    dry_run: bool = False,
    template: str = PARAMETER_TEMPLATE,
) -> list[Job]:
    """Create a whole tournament (README.md): `schedule` turned into jobs
    T:000001:A-vs-B, ... in schedule order, stored in one `add_jobs` call.

    Args:
        seed: seeds the schedule's RNG (shuffle order and game seeds); random when None.
        dry_run: render and check, store nothing (numbers start at 1).

    Raises:
        DuplicateTournamentError: the tournament exists (nothing was stored).
        JobInputError, UnknownTeamError, TemplateError: nothing was stored.
        StoreError: the store failed.
    """
    check_tournament_name(name)
    known = renderer.known_teams()
    unknown = [team for team in teams if team not in known]
    if unknown:
        raise UnknownTeamError(
            f"unknown team(s) {', '.join(map(repr, unknown))}: no team-<NAME>.j2 for them in "
            f"{renderer.templates_dir}; known teams: {', '.join(known) or '(none)'}"
        )
    games = schedule(teams, iterations, shuffle, random.Random(seed))
    if store.tournament_exists(name):
        raise DuplicateTournamentError(
            f"tournament {name!r} exists already; choose another name "
            "(create-sim-job adds single games to an existing one)"
        )
    pairings: dict[tuple[str, str], JobParams] = {}
    for game in games:
        pairing = (game.cyan, game.magenta)
        if pairing not in pairings:
            pairings[pairing] = _render_checked(
                renderer, name, game.cyan, game.magenta, template, game.seed
            )
    first = 1 if dry_run else store.reserve_numbers(name, len(games))
    jobs = [
        Job(
            name=job_name(name, first + index, game.cyan, game.magenta, JOB_NAME_DIGITS),
            tournament=name,
            team_cyan=game.cyan,
            team_magenta=game.magenta,
            seed=game.seed,
            params=copy.deepcopy(pairings[(game.cyan, game.magenta)]),
            iteration=game.iteration,
            template=template,
        )
        for index, game in enumerate(games)
    ]
    if not dry_run:
        _add(store, jobs)
        log.info("created tournament %s: %d jobs", name, len(jobs))
    return jobs


def update_jobs(
    store: JobStore,
    renderer: TemplateRenderer,
    tournament: str,
    *,
    dry_run: bool = False,
) -> list[tuple[str, str]]:
    """Re-render the pending jobs of `tournament` (after a change to the
    parameter template or a team fragment) and store the parameters that
    changed. Manifest templates (*.yaml.j2) need no update: the controller
    renders them when it runs a job.

    Every job is rendered and checked before any is stored.

    Returns:
        (job name, unified diff of the parameter document) for each job
        whose parameters changed and were stored (or would be, with dry_run).
        A job claimed meanwhile is left out.

    Raises:
        JobInputError: no such tournament.
        UnknownTeamError, TemplateError: nothing was stored.
        StoreError: the store failed.
    """
    if not store.tournament_exists(tournament):
        raise JobInputError(f"no tournament {tournament!r} in the store")
    changed: list[tuple[Job, JobParams, str]] = []
    rendered: dict[tuple[str, str, str], JobParams] = {}
    for job in store.list_jobs(tournament, [JobState.PENDING]):
        magenta = job.team_magenta or NO_TEAM
        key = (job.team_cyan, magenta, job.template)
        if key not in rendered:
            rendered[key] = _render_checked(
                renderer, tournament, job.team_cyan, magenta, job.template, job.seed
            )
        new = rendered[key]
        if new.to_doc() != job.params.to_doc():
            changed.append((job, new, _diff(job, new)))
    result = []
    for job, new, diff in changed:
        if not dry_run and not store.update_params(job.name, copy.deepcopy(new)):
            log.warning("%s is no longer pending; left as it was", job.name)
            continue
        result.append((job.name, diff))
    return result


# ---- helpers -------------------------------------------------------------------------
def _render_checked(
    renderer: TemplateRenderer,
    tournament: str,
    cyan: str,
    magenta: str,
    template: str,
    game_seed: int,
) -> JobParams:
    """Render the parameters and every manifest (validated), as the controller will."""
    params = renderer.render_parameters(tournament, cyan, magenta, template=template)
    probe = job_name(tournament, 0, cyan, "" if magenta == NO_TEAM else magenta, JOB_NAME_DIGITS)
    try:
        renderer.render_game(params, namespace=CHECK_NAMESPACE, job_name=probe, game_seed=game_seed)
    except TemplateError as error:
        raise TemplateError(f"{error} (in the game {cyan} vs {magenta})") from error
    return params


def _next_number_guess(store: JobStore, tournament: str) -> int:
    """For a dry run: the number after the tournament's highest (reserving
    would consume the counter, and a dry run stores nothing)."""
    numbers = [1]
    for job in store.list_jobs(tournament):
        part = job.name[len(tournament) + 1 :].split(":", 1)[0]
        if part.isdigit():
            numbers.append(int(part) + 1)
    return max(numbers)


def _add(store: JobStore, jobs: list[Job]) -> None:
    try:
        store.add_jobs(jobs)
    except DuplicateJobError as error:
        # Numbers are reserved, so this means someone stored jobs under our
        # names by hand; nothing was stored.
        raise PermanentError(f"{error} (stored by hand under reserved numbers?)") from error


def _diff(job: Job, new: JobParams) -> str:
    old_text, new_text = job.params.parameter_doc_yaml, new.parameter_doc_yaml
    if old_text == new_text:  # same document, other data (e.g. stored by an older version)
        old_text = _lines_of(job.params.to_doc())
        new_text = _lines_of(new.to_doc())
    return "".join(
        difflib.unified_diff(
            _with_newlines(old_text),
            _with_newlines(new_text),
            fromfile=f"{job.name} (stored)",
            tofile=f"{job.name} (rendered now)",
        )
    )


def _lines_of(doc: object) -> str:
    return yaml.safe_dump(doc, sort_keys=True)


def _with_newlines(text: str) -> list[str]:
    return [line if line.endswith("\n") else line + "\n" for line in text.splitlines(True)]
