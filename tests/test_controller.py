"""The controller: one claimed job played on the local backend with the shipped
templates, a real refbox, run-game and agents, against a real SQLite store.

Games are shortened (the refbox gets `--rule production_time=...`) by a
renderer wrapper that adjusts the rendered objects as data (STYLE rule 9);
the same wrapper makes a refbox crash. `collect_report` is tested on its
own with a tiny in-test backend that only serves logs.
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from sim_ctrl.agents import make_agent
from sim_ctrl.config import default_templates_dir
from sim_ctrl.errors import StoreError, TemporaryError
from sim_ctrl.jobs.model import Claim, Job, JobState, TemplateParameter
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.jobs.tournament import create_sim_job
from sim_ctrl.runner.backends.base import (
    Backend,
    ContainerOutcome,
    GameContext,
    Handle,
    Manifest,
    WaitOutcome,
)
from sim_ctrl.runner.backends.local import LocalBackend
from sim_ctrl.runner.controller import (
    Result,
    RunOptions,
    Shutdown,
    collect_report,
    game_namespace,
    last_json_object,
    render_game,
    run_job,
)
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.sim.report import validate_report
from sim_ctrl.store.base import JobStore, open_store

SHORT_RULES = ("production_time=120", "overtime=0")
"""Game seconds of a test game (a full one is 900 s of game time, ~2.5 s of wall time)."""


class AdjustedRenderer:
    """The shipped templates, with the refbox container changed by `adjust`."""

    def __init__(self, adjust: Callable[[dict[str, Any]], None]):
        self.inner = TemplateRenderer(default_templates_dir())
        self.adjust = adjust
        self.control_keys: list[str] = []

    def render_manifests(
        self,
        param: TemplateParameter,
        *,
        namespace: str,
        job_name: str,
        game_seed: int,
        control_key: str,
    ) -> list[dict[str, Any]]:
        self.control_keys.append(control_key)
        objects = self.inner.render_manifests(
            param,
            namespace=namespace,
            job_name=job_name,
            game_seed=game_seed,
            control_key=control_key,
        )
        for obj in objects:
            for container in (obj.get("spec") or {}).get("containers") or []:
                if container["name"] == "refbox":
                    self.adjust(container)
        return objects


def short_game(container: dict[str, Any]) -> None:
    container["args"] = [*container.get("args", []), *(f"--rule={r}" for r in SHORT_RULES)]


def realtime_game(container: dict[str, Any]) -> None:
    """A realtime game of 15 minutes: it cannot end on its own during a test (a whole
    lockstep game may take well under a second)."""
    container["args"] = [*container.get("args", []), "--time-mode", "realtime"]


def crashing_refbox(container: dict[str, Any]) -> None:
    container["args"] = ["--time-mode", "bogus"]  # rcll-refbox refuses it and exits 2


def foreign_image(container: dict[str, Any]) -> None:
    container["image"] = "example.org/not-a-local-image:1"  # the local backend cannot run it


@pytest.fixture
def store(tmp_path: Path) -> Iterator[JobStore]:
    opened = open_store(f"sqlite:///{tmp_path / 'jobs.sqlite'}")
    yield opened
    opened.close()


def options(**overrides: Any) -> RunOptions:
    values: dict[str, Any] = {
        "lease_seconds": 10.0,
        "heartbeat_seconds": 0.2,
        "retry_backoff_seconds": 0.0,
        "game_timeout": 60.0,
        "worker": "test",
    }
    values.update(overrides)
    return RunOptions(**values)


def claim_one(store: JobStore, cyan: str = "greedy", magenta: str = "idle", seed: int = 5) -> Claim:
    create_sim_job(store, TemplateRenderer(default_templates_dir()), "T", cyan, magenta, seed=seed)
    claim = store.claim("test", lease_seconds=10.0, retry_backoff_seconds=0.0)
    assert claim is not None
    return claim


# ---- pure parts --------------------------------------------------------------------
def test_namespaces_are_dns_labels_unique_per_try() -> None:
    assert game_namespace("T:000007:A-vs-B", 1) == "sim-t-000007-a-vs-b-1"
    assert game_namespace("T:000007:A-vs-B", 2) == "sim-t-000007-a-vs-b-2"
    long_a = game_namespace("Tournament:000001:" + "x" * 80 + "-vs-a", 1)
    long_b = game_namespace("Tournament:000001:" + "x" * 80 + "-vs-b", 1)
    assert len(long_a) <= 63 and long_a != long_b and long_a.endswith("-1")
    assert all((c.isalnum() and c.islower()) or c.isdigit() or c == "-" for c in long_a)


def test_the_report_is_the_last_line_that_parses_as_a_json_object() -> None:
    output = 'starting\n{"a": 1}\n{"report": 2}\n[1, 2]\n{broken\nrun-game: done\n'
    assert last_json_object(output) == {"report": 2}
    assert last_json_object("nothing here\n") is None


class LogsOnly(Backend):
    """Serves fixed logs; collect_report needs nothing else."""

    def __init__(self, logs: dict[str, str]):
        self.outputs = logs

    def launch(self, objects: list[Manifest], context: GameContext) -> Handle:
        raise NotImplementedError

    def wait(self, handle: Handle, sufficient: list[str], timeout: float) -> WaitOutcome:
        raise NotImplementedError

    def logs(self, handle: Handle, pod: str, container: str) -> str:
        return self.outputs.get(f"{pod}/{container}", "")

    def teardown(self, handle: Handle) -> None:
        raise NotImplementedError


def test_collect_report_checks_exit_codes_schema_and_the_game(store: JobStore) -> None:
    job = claim_one(store).job
    game = Game(
        job.seed,
        TeamSetup(name="greedy", agent=make_agent("idle"), robots=1),
        TeamSetup(name="idle", agent=make_agent("idle"), robots=1),
        RulesConfig.from_dict({"production_time": 30.0, "overtime": 0.0}),
    )
    good = game.play()
    good["start-time"] = good["end-time"] = "2026-01-01T00:00:00+00:00"
    validate_report(good)
    waited = WaitOutcome(
        True,
        False,
        [
            ContainerOutcome("rcll-sim", "refbox", "terminated", 0),
            ContainerOutcome("rcll-sim", "run-game", "terminated", 0),
        ],
    )

    def collect(output: str, refbox: str = "") -> dict[str, Any]:
        backend = LogsOnly({"rcll-sim/run-game": output, "rcll-sim/refbox": refbox})
        return collect_report(backend, Handle(), waited, ["run-game"], job)

    assert collect("run-game: starting\n" + json.dumps(good) + "\n") == good
    with pytest.raises(TemporaryError, match="printed no game report"):
        collect("run-game: lost the refbox\n")
    with pytest.raises(TemporaryError, match="invalid report"):
        collect(json.dumps({**good, "winner": "NOBODY"}))
    with pytest.raises(TemporaryError, match="report of another game"):
        collect(json.dumps({**good, "seed": job.seed + 1}))
    waited.containers[0] = ContainerOutcome("rcll-sim", "refbox", "terminated", 1, "Error")
    with pytest.raises(TemporaryError, match=r"rcll-sim/refbox exited with code 1.*Traceback"):
        collect(json.dumps(good), refbox="Traceback (most recent call last):\n")


# ---- whole games ---------------------------------------------------------------------
def test_a_claimed_job_is_played_and_completed_with_one_valid_report(
    store: JobStore,
) -> None:
    claim = claim_one(store)
    outcome = run_job(
        store, claim, AdjustedRenderer(short_game), LocalBackend(), options(), claim_seconds=0.01
    )
    assert outcome.result is Result.COMPLETED, outcome.reason
    assert outcome.namespace == "sim-t-000001-greedy-vs-idle-1"
    job = store.get(claim.job.name)
    assert job is not None and job.status is JobState.COMPLETED and job.failures == []
    report = store.report(job.name)
    assert report is not None
    validate_report(report)
    assert report["teams"] == ["greedy", "idle"] and report["seed"] == 5
    assert report["rules"]["production_time"] == 120
    assert report["total-points"][0] > 0 and report["total-points"][1] == 0
    timings = outcome.timings
    assert timings.claim == 0.01 and timings.game > 0 and timings.teardown >= 0
    assert 0 < timings.overhead < 2.0


def test_a_crashed_refbox_fails_the_try_at_once_with_its_output(store: JobStore) -> None:
    claim = claim_one(store)
    started = time.monotonic()
    outcome = run_job(store, claim, AdjustedRenderer(crashing_refbox), LocalBackend(), options())
    assert time.monotonic() - started < 10  # not run-game's connect timeout
    assert outcome.result is Result.REQUEUED
    assert "rcll-sim/refbox exited with code 2" in outcome.reason
    assert "time_mode must be lockstep or realtime" in outcome.reason
    job = store.get(claim.job.name)
    assert job is not None and job.status is JobState.PENDING and job.tries == 1
    assert [f.reason for f in job.failures] == [outcome.reason]
    assert store.report(job.name) is None


def test_a_game_over_time_fails_the_try(store: JobStore) -> None:
    claim = claim_one(store)
    outcome = run_job(
        store, claim, AdjustedRenderer(realtime_game), LocalBackend(), options(game_timeout=0.5)
    )
    assert outcome.result is Result.REQUEUED
    assert "did not end within 0.5 s" in outcome.reason
    assert "rcll-sim/run-game" in outcome.reason


def test_a_permanent_error_says_so_and_fails_the_job_at_once(store: JobStore) -> None:
    claim = claim_one(store)
    claim.job.params.template_parameters[0].template = "no-such-template"
    outcome = run_job(store, claim, AdjustedRenderer(short_game), LocalBackend(), options())
    assert outcome.result is Result.FAILED
    assert outcome.reason.startswith("permanent error")
    assert "no-such-template.yaml.j2" in outcome.reason
    job = store.get(claim.job.name)
    assert job is not None and job.status is JobState.FAILED and job.tries == 1
    assert [f.reason for f in job.failures] == [outcome.reason]


def test_a_backend_permanent_error_costs_one_try_and_requeues(store: JobStore) -> None:
    # "no local command: use the docker backend" is about the runner, not the
    # job: a misconfigured runner must not fail a whole tournament in seconds.
    claim = claim_one(store)
    outcome = run_job(store, claim, AdjustedRenderer(foreign_image), LocalBackend(), options())
    assert outcome.result is Result.REQUEUED
    assert outcome.reason.startswith("permanent error")
    assert "no local command" in outcome.reason
    assert "not-a-local-image" in outcome.reason
    job = store.get(claim.job.name)
    assert job is not None and job.status is JobState.PENDING and job.tries == 1
    assert [f.reason for f in job.failures] == [outcome.reason]
    # The next tries are normal tries; after the last the job fails.
    while (again := store.claim("test", lease_seconds=10.0, retry_backoff_seconds=0.0)) is not None:
        last = run_job(store, again, AdjustedRenderer(foreign_image), LocalBackend(), options())
    assert last.result is Result.FAILED
    job = store.get(claim.job.name)
    assert job is not None and job.status is JobState.FAILED and job.tries > 1
    assert len(job.failures) == job.tries


def test_every_try_renders_the_game_with_a_fresh_controller_key() -> None:
    renderer = AdjustedRenderer(lambda c: None)
    params = renderer.inner.render_parameters("T", "greedy", "idle")
    job = Job("T:000001:greedy-vs-idle", "T", "greedy", "idle", 5, params)
    first, _ = render_game(renderer, job, "sim-a-1")
    second, _ = render_game(renderer, job, "sim-a-2")
    keys = [
        next(o for o in objects if o["kind"] == "Secret")["stringData"]["control_key"]
        for objects in (first, second)
    ]
    assert keys[0] != keys[1]
    assert all(re.fullmatch(r"[0-9a-f]{32}", key) for key in keys)
    # one key per try, the same for every entry of the game
    entries = len(params.template_parameters)
    assert renderer.control_keys == [keys[0]] * entries + [keys[1]] * entries


def test_an_aborted_game_is_requeued_as_interrupted(store: JobStore) -> None:
    claim = claim_one(store)
    shutdown = Shutdown()
    threading.Timer(0.8, lambda: (shutdown.request("SIGINT"), shutdown.request("SIGINT"))).start()
    outcome = run_job(
        store, claim, AdjustedRenderer(realtime_game), LocalBackend(), options(), shutdown=shutdown
    )
    assert outcome.interrupted and outcome.result is Result.REQUEUED
    assert outcome.reason == "interrupted: the runner was stopped (SIGINT)"
    job = store.get(claim.job.name)
    assert job is not None and job.status is JobState.PENDING


def test_a_lost_lease_abandons_the_game_without_touching_the_job(store: JobStore) -> None:
    claim = claim_one(store)

    def steal() -> None:
        # Another runner that finds the lease expired settles it and takes the job.
        taken = store.claim(
            "thief", lease_seconds=10.0, retry_backoff_seconds=0.0, now=time.time() + 11
        )
        assert taken is not None and taken.job.name == claim.job.name

    threading.Timer(0.8, steal).start()
    outcome = run_job(store, claim, AdjustedRenderer(realtime_game), LocalBackend(), options())
    assert outcome.result is Result.LOST
    job = store.get(claim.job.name)
    assert job is not None and job.status is JobState.RUNNING and job.claimed_by == "thief"
    assert job.tries == 2 and store.report(job.name) is None


# ---- the claim's heartbeat -------------------------------------------------------------
class Slow(Backend):
    """The local backend (real game processes) with a launch and a teardown that take
    longer, as the Docker backend's do under load."""

    def __init__(
        self,
        *,
        launch_seconds: float = 0.0,
        teardown_seconds: float = 0.0,
        events: list[str] | None = None,
    ):
        self.inner = LocalBackend()
        self.launch_seconds = launch_seconds
        self.teardown_seconds = teardown_seconds
        self.events = [] if events is None else events
        """Gets "teardown" when the teardown starts."""

    def launch(self, objects: list[Manifest], context: GameContext) -> Handle:
        time.sleep(self.launch_seconds)
        return self.inner.launch(objects, context)

    def wait(self, handle: Handle, sufficient_containers: list[str], timeout: float) -> WaitOutcome:
        return self.inner.wait(handle, sufficient_containers, timeout)

    def logs(self, handle: Handle, pod: str, container: str) -> str:
        return self.inner.logs(handle, pod, container)

    def teardown(self, handle: Handle) -> None:
        self.events.append("teardown")
        self.inner.teardown(handle)
        time.sleep(self.teardown_seconds)


def recorded(store: JobStore, monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Each heartbeat as it is sent ("beat") and each complete as it returns, in order."""
    events: list[str] = []
    heartbeat, complete = store.heartbeat, store.complete

    def beat(*args: Any, **kwargs: Any) -> bool:
        events.append("beat")
        return heartbeat(*args, **kwargs)

    def completed(*args: Any, **kwargs: Any) -> bool:
        answer = complete(*args, **kwargs)
        events.append(f"complete {answer}")
        return answer

    monkeypatch.setattr(store, "heartbeat", beat)
    monkeypatch.setattr(store, "complete", completed)
    return events


def test_no_heartbeat_after_the_job_is_completed_nor_a_lost_claim_warned(
    store: JobStore, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    # A teardown of many heartbeat intervals (the Docker backend's under load): the beats
    # used to go on through it, the store refused them (the job was completed) and the
    # runner warned "the claim is no longer ours" for a game it had completed.
    claim = claim_one(store)
    events = recorded(store, monkeypatch)
    outcome = run_job(
        store,
        claim,
        AdjustedRenderer(short_game),
        Slow(teardown_seconds=1.0, events=events),
        options(heartbeat_seconds=0.05),
    )
    assert outcome.result is Result.COMPLETED, outcome.reason
    assert "beat" in events  # it beat during the game
    # and had stopped before the teardown (20 intervals long) began
    assert "complete True" in events and events[-1] == "teardown", events[-4:]
    assert "no longer ours" not in caplog.text


def test_a_launch_longer_than_the_lease_keeps_the_claim(store: JobStore) -> None:
    # The heartbeat runs beside a launch that blocks longer than the lease: no other
    # runner gets the job meanwhile, and the game is completed once.
    claim = claim_one(store)
    lease = 3.0
    taken: list[Claim | None] = []
    done = threading.Event()

    def other_runner() -> None:
        while not done.wait(0.1):
            taken.append(store.claim("other", lease_seconds=10.0, retry_backoff_seconds=0.0))

    thief = threading.Thread(target=other_runner)
    thief.start()
    try:
        outcome = run_job(
            store,
            claim,
            AdjustedRenderer(short_game),
            Slow(launch_seconds=lease + 1.0),
            options(lease_seconds=lease, heartbeat_seconds=0.1),
        )
    finally:
        done.set()
        thief.join()
    assert outcome.result is Result.COMPLETED, outcome.reason
    assert len(taken) > 10 and not any(taken)
    job = store.get(claim.job.name)
    assert job is not None and job.status is JobState.COMPLETED and job.tries == 1


def test_a_claim_taken_while_the_heartbeat_could_not_reach_the_store_is_never_completed(
    store: JobStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The heartbeat fails (the store is locked, say) longer than the lease; another runner
    # takes the job; the game ends before anything notices. Its report is dropped, the
    # outcome says why (lost, counted in the run's summary), the other runner's try stands.
    claim = claim_one(store)

    def unreachable(*args: Any, **kwargs: Any) -> bool:
        raise StoreError("database is locked")

    monkeypatch.setattr(store, "heartbeat", unreachable)
    taken = store.claim(
        "thief", lease_seconds=10.0, retry_backoff_seconds=0.0, now=time.time() + 11
    )
    assert taken is not None and taken.job.name == claim.job.name
    outcome = run_job(
        store, claim, AdjustedRenderer(short_game), LocalBackend(), options(heartbeat_seconds=0.05)
    )
    assert outcome.result is Result.LOST
    assert outcome.reason == "the claim was taken over before the report was stored"
    job = store.get(claim.job.name)
    assert job is not None and job.status is JobState.RUNNING and job.claimed_by == "thief"
    assert store.report(job.name) is None and job.tries == 2
