"""Schedules and job creation (README.md): what is stored, what is not.

Issue: "a tournament is stored whole or not at all"; "bad inputs (unknown
team, template syntax error, undefined variable) → clear error, nothing
stored"; the two colour orders of a pairing in one iteration share a seed.
"""

from __future__ import annotations

import json
import random
import shutil
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest

from sim_ctrl.config import default_templates_dir
from sim_ctrl.errors import DuplicateTournamentError, TemplateError, UnknownTeamError
from sim_ctrl.jobs.model import JobState
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.jobs.tournament import (
    JobInputError,
    create_sim_job,
    create_tournament,
    estimate_duration,
    schedule,
    update_jobs,
)
from sim_ctrl.store.base import JobStore, open_store

TEAMS = ["greedy", "idle", "pddl"]


@pytest.fixture
def store(tmp_path: Path) -> Iterator[JobStore]:
    opened = open_store(str(tmp_path / "jobs.sqlite"))
    yield opened
    opened.close()


@pytest.fixture
def templates(tmp_path: Path) -> Path:
    folder = tmp_path / "templates"
    shutil.copytree(default_templates_dir(), folder)
    return folder


@pytest.fixture
def renderer(templates: Path) -> TemplateRenderer:
    return TemplateRenderer(templates)


# ---- schedules --------------------------------------------------------------------------
@pytest.mark.parametrize(("teams", "iterations"), [(2, 1), (2, 3), (3, 2), (5, 1)])
def test_schedule_counts_and_colours(teams: int, iterations: int) -> None:
    names = [f"t{i}" for i in range(teams)]
    games = schedule(names, iterations, rng=random.Random(1))
    assert len(games) == teams * (teams - 1) * iterations
    pairs = Counter((g.cyan, g.magenta) for g in games)
    # every ordered pair (both colours of every pairing) once per iteration
    assert set(pairs) == {(a, b) for a in names for b in names if a != b}
    assert set(pairs.values()) == {iterations}
    assert [g.iteration for g in games] == sorted(g.iteration for g in games)


def test_both_colours_of_a_pairing_share_a_seed_per_iteration() -> None:
    games = schedule(["a", "b", "c"], 3, rng=random.Random(5))
    seeds: dict[tuple[int, frozenset[str]], set[int]] = {}
    for game in games:
        seeds.setdefault((game.iteration, frozenset((game.cyan, game.magenta))), set()).add(
            game.seed
        )
    assert len(seeds) == 3 * 3
    assert all(len(s) == 1 for s in seeds.values())
    assert len({next(iter(s)) for s in seeds.values()}) == 9  # and differ between them


def test_shuffle_changes_order_not_the_games() -> None:
    plain = schedule([*TEAMS, "x", "y"], 2, rng=random.Random(3))
    shuffled = schedule([*TEAMS, "x", "y"], 2, shuffle=True, rng=random.Random(3))
    assert plain != shuffled
    assert Counter(plain) == Counter(shuffled)  # same games, same seeds
    assert [g.iteration for g in shuffled] == sorted(g.iteration for g in shuffled)


def test_schedule_is_reproducible_with_a_seed() -> None:
    assert schedule(TEAMS, 2, True, random.Random(9)) == schedule(TEAMS, 2, True, random.Random(9))


@pytest.mark.parametrize(
    ("teams", "iterations", "message"),
    [(["a"], 1, "at least two teams"), (["a", "a"], 1, "more than once"), (["a", "b"], 0, "1")],
)
def test_schedule_rejects_bad_input(teams: list[str], iterations: int, message: str) -> None:
    with pytest.raises(JobInputError, match=message):
        schedule(teams, iterations)


def test_estimate_duration() -> None:
    assert estimate_duration(12, 20, 4) == 60
    assert estimate_duration(13, 20, 4) == 80
    assert estimate_duration(1, 1.5, 1) == 1.5


# ---- creating jobs -------------------------------------------------------------------------
def test_create_tournament_stores_every_game(store: JobStore, renderer: TemplateRenderer) -> None:
    jobs = create_tournament(store, renderer, "Cup", ["greedy", "pddl"], 3, seed=1)
    stored = store.list_jobs("Cup")
    assert [j.name for j in stored] == [j.name for j in jobs]
    assert [j.name for j in stored[:2]] == [
        "Cup:000001:greedy-vs-pddl",
        "Cup:000002:pddl-vs-greedy",
    ]
    assert len(stored) == 6
    assert all(j.status is JobState.PENDING for j in stored)
    assert [j.iteration for j in stored] == [1, 1, 2, 2, 3, 3]
    # both colour orders of an iteration share the game seed
    for first, second in zip(stored[::2], stored[1::2], strict=True):
        assert first.seed == second.seed
        assert (first.team_cyan, first.team_magenta) == (second.team_magenta, second.team_cyan)
    assert len({j.seed for j in stored}) == 3
    job = stored[0]
    assert job.params.parameter_vars["team_name_magenta"] == "pddl"
    assert job.params.template_parameters[0].template == "sim-refbox"
    assert job.template == "game.yaml.j2"


def test_tournament_seed_makes_it_reproducible(store: JobStore, renderer: TemplateRenderer) -> None:
    a = create_tournament(store, renderer, "A", TEAMS, 2, shuffle=True, seed=4, dry_run=True)
    b = create_tournament(store, renderer, "A", TEAMS, 2, shuffle=True, seed=4, dry_run=True)
    assert [(j.name, j.seed) for j in a] == [(j.name, j.seed) for j in b]


def test_the_counter_continues_across_create_sim_job(
    store: JobStore, renderer: TemplateRenderer
) -> None:
    create_tournament(store, renderer, "Cup", ["greedy", "idle"], 1)
    job = create_sim_job(store, renderer, "Cup", "idle", "greedy", seed=17)
    assert job.name == "Cup:000003:idle-vs-greedy"
    assert job.seed == 17
    single = create_sim_job(store, renderer, "Cup", "greedy")
    assert single.name == "Cup:000004:greedy"
    assert single.team_magenta == ""
    assert store.get("Cup:000004:greedy") is not None
    assert len(store.list_jobs("Cup")) == 4


def test_create_sim_job_starts_a_new_tournament(
    store: JobStore, renderer: TemplateRenderer
) -> None:
    job = create_sim_job(store, renderer, "TestGame", "greedy", "pddl")
    assert job.name == "TestGame:000001:greedy-vs-pddl"
    assert 1 <= job.seed < 2**31
    assert store.tournament_exists("TestGame")


def test_duplicate_tournament_stores_nothing(store: JobStore, renderer: TemplateRenderer) -> None:
    create_sim_job(store, renderer, "Cup", "greedy")
    with pytest.raises(DuplicateTournamentError, match="Cup"):
        create_tournament(store, renderer, "Cup", TEAMS, 1)
    with pytest.raises(DuplicateTournamentError):
        create_tournament(store, renderer, "Cup", TEAMS, 1, dry_run=True)
    assert [j.name for j in store.list_jobs()] == ["Cup:000001:greedy"]


def test_unknown_team_stores_nothing(store: JobStore, renderer: TemplateRenderer) -> None:
    known = r"'Carologistics'.*known teams: clips, greedy, idle"
    with pytest.raises(UnknownTeamError, match=known):
        create_tournament(store, renderer, "Cup", ["greedy", "Carologistics"], 1)
    with pytest.raises(UnknownTeamError):
        create_sim_job(store, renderer, "Cup", "greedy", "Carologistics")
    with pytest.raises(UnknownTeamError):
        create_tournament(store, renderer, "Cup", ["greedy", "none"], 1)
    assert store.list_jobs() == []
    assert not store.tournament_exists("Cup")


def test_bad_tournament_name(store: JobStore, renderer: TemplateRenderer) -> None:
    for name in ("", "a:b", "with space", "a/b"):
        with pytest.raises(JobInputError, match="tournament name"):
            create_sim_job(store, renderer, name, "greedy")
    assert store.list_jobs() == []


def break_manifest(templates: Path, replacement: str) -> None:
    """Break agent-pod.yaml.j2: only some games use it, after the first one rendered fine."""
    path = templates / "agent-pod.yaml.j2"
    path.write_text(path.read_text().replace("{{ image | tojson }}", replacement))


@pytest.mark.parametrize(
    ("replacement", "message"),
    [
        ("{{ image | tojson }", r"agent-pod\.yaml\.j2:\d+: template syntax error"),
        ("{{ agent_imag }}", r"agent-pod\.yaml\.j2:\d+: undefined variable: 'agent_imag'"),
        ("[1, 2]", r"Pod/agent-cyan .*image"),
    ],
    ids=["syntax", "undefined", "invalid-object"],
)
def test_a_broken_template_stores_nothing(
    store: JobStore, templates: Path, replacement: str, message: str
) -> None:
    break_manifest(templates, replacement)
    renderer = TemplateRenderer(templates)
    with pytest.raises(TemplateError, match=message):
        create_tournament(store, renderer, "Cup", TEAMS, 2)
    with pytest.raises(TemplateError, match=message):
        create_sim_job(store, renderer, "Cup", "greedy")
    assert store.list_jobs() == []
    # no number was reserved either: fixed templates start at 1
    shutil.copy(default_templates_dir() / "agent-pod.yaml.j2", templates / "agent-pod.yaml.j2")
    jobs = create_tournament(store, TemplateRenderer(templates), "Cup", TEAMS, 1)
    assert jobs[0].name == "Cup:000001:greedy-vs-idle"


def test_creation_checks_the_sim_pod_and_its_secret_with_a_dummy_controller_key(
    store: JobStore, templates: Path
) -> None:
    # The key is drawn per try at run time: nothing about it is stored.
    job = create_sim_job(store, TemplateRenderer(templates), "Cup", "greedy", "idle")
    stored = json.dumps(job.params.to_doc())
    assert "control_key" not in stored and "0" * 32 not in stored
    # The check does render the Secret (with the dummy key) and validates it.
    sim = templates / "sim-refbox.yaml.j2"
    sim.write_text(sim.read_text().replace("stringData:", "stringdata:"))
    with pytest.raises(TemplateError, match=r"Secret/rcll-sim-control .*stringdata"):
        create_sim_job(store, TemplateRenderer(templates), "Cup", "greedy", "idle")
    assert [j.name for j in store.list_jobs()] == [job.name]


def test_dry_run_stores_nothing(store: JobStore, renderer: TemplateRenderer) -> None:
    jobs = create_tournament(store, renderer, "Cup", TEAMS, 2, dry_run=True)
    assert len(jobs) == 12
    assert jobs[0].name == "Cup:000001:greedy-vs-idle"
    job = create_sim_job(store, renderer, "Cup", "greedy", dry_run=True)
    assert job.name == "Cup:000001:greedy"
    assert store.list_jobs() == []
    assert not store.tournament_exists("Cup")
    create_sim_job(store, renderer, "Cup", "greedy")
    assert create_sim_job(store, renderer, "Cup", "idle", dry_run=True).name == "Cup:000002:idle"
    assert create_sim_job(store, renderer, "Cup", "idle").name == "Cup:000002:idle"


# ---- update-jobs ----------------------------------------------------------------------------
def test_update_jobs_rerenders_only_pending_jobs(
    store: JobStore, templates: Path, renderer: TemplateRenderer
) -> None:
    create_tournament(store, renderer, "Cup", ["greedy", "idle"], 2)
    claimed = store.claim("w", tournament="Cup", lease_seconds=60, retry_backoff_seconds=0)
    assert claimed is not None and claimed.job.name == "Cup:000001:greedy-vs-idle"
    assert update_jobs(store, renderer, "Cup") == []  # nothing changed yet

    fragment = templates / "team-greedy.j2"
    fragment.write_text(fragment.read_text().replace('"key-greedy"', '"new-key"'))
    changed_renderer = TemplateRenderer(templates)

    preview = update_jobs(store, changed_renderer, "Cup", dry_run=True)
    assert [name for name, _ in preview] == [
        "Cup:000002:idle-vs-greedy",
        "Cup:000003:greedy-vs-idle",
        "Cup:000004:idle-vs-greedy",
    ]
    assert all(
        j.params.template_parameters[0].vars["team_cyan"]["crypto_key"] != "new-key"
        for j in store.list_jobs("Cup")
    )

    changes = update_jobs(store, changed_renderer, "Cup")
    assert changes == preview
    diff = dict(changes)["Cup:000003:greedy-vs-idle"]
    assert '-      crypto_key: "key-greedy"' in diff.splitlines()
    assert '+      crypto_key: "new-key"' in diff.splitlines()
    stored = {j.name: j for j in store.list_jobs("Cup")}
    sim = stored["Cup:000003:greedy-vs-idle"].params.template_parameters[0]
    assert sim.vars["team_cyan"]["crypto_key"] == "new-key"
    running = stored["Cup:000001:greedy-vs-idle"].params.template_parameters[0]
    assert running.vars["team_cyan"]["crypto_key"] == "key-greedy"
    assert update_jobs(store, changed_renderer, "Cup") == []


def test_update_jobs_with_a_broken_template_changes_nothing(
    store: JobStore, templates: Path, renderer: TemplateRenderer
) -> None:
    create_tournament(store, renderer, "Cup", ["greedy", "idle"], 1)
    before = [j.params.to_doc() for j in store.list_jobs("Cup")]
    (templates / "team-idle.j2").write_text("{% set num_robots = %}\n")
    with pytest.raises(TemplateError, match=r"team-idle\.j2:1"):
        update_jobs(store, TemplateRenderer(templates), "Cup")
    assert [j.params.to_doc() for j in store.list_jobs("Cup")] == before


def test_update_jobs_of_an_unknown_tournament(store: JobStore, renderer: TemplateRenderer) -> None:
    with pytest.raises(JobInputError, match="no tournament 'Nope'"):
        update_jobs(store, renderer, "Nope")
