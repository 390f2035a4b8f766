"""One claimed job of run-sim-jobs: play its game on a backend and record the outcome.

`run_job` renders each of the job's template parameters into Kubernetes
objects (with `namespace`, `job_name`, `game_seed` and `control_key`, a
fresh random refbox controller key per try: only the sim pod gets it, so no
team's agent can connect to the refbox as its controller and start the game
early), launches them all, waits until the union of the
`sufficient_containers` has terminated (heartbeating the claim from a
background thread), takes the game report from the last JSON line of the
run-game container's output, validates it and completes the job; teardown
always runs.

Failure semantics (DESIGN "Failure semantics"): every failure of a try is
recorded with `JobStore.fail(reason)`, so the job is requeued until its
tries are used up and then failed, with one reason per try. Infrastructure
failures are: a container of the sim pod (a pod that holds a sufficient
container) exiting non-zero, e.g. a crashed refbox, which fails the try at
once; run-game exiting non-zero or printing no valid report; the game
timeout; a backend error. A `TemplateError` or `UnknownTeamError` (the
job's templates are missing or do not render) fails the job at once, with
"permanent error" in the reason: the job can never render, so retrying
cannot help (after the fix, create-sim-job plays the game again). Any other
`PermanentError` (a backend's, e.g. an image without a local command: use
the docker backend) describes the runner, not the job: its reason says
"permanent error" too, but it counts as a normal try, so a misconfigured
runner does not fail a whole tournament in seconds; another runner, or this
one fixed, may still play the job. A team agent that crashes is not a
failure here: the game goes on and the report says so. If the claim is no
longer ours (lease expired and another runner took the job), the game is
dropped without touching the job. An abort (`Shutdown`, second request)
records "interrupted" as the reason of the try. If the store itself is gone
(`StoreGoneError`: its SQLite file was deleted or replaced), noticed by the
heartbeat or when the report is stored, the game is abandoned at once and
the outcome is lost: nothing can be recorded, and the worker stops at its
next claim.

Called by the worker threads of `runner.controller.run_sim_jobs` and by
tests; `runner.controller` re-exports the public names.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import secrets
import threading
import time
from typing import Any, Protocol

from sim_ctrl.errors import (
    PermanentError,
    StoreError,
    StoreGoneError,
    TemplateError,
    TemporaryError,
    UnknownTeamError,
)
from sim_ctrl.jobs.model import Claim, Job, JobState, TemplateParameter
from sim_ctrl.runner.backends.base import (
    Backend,
    ContainerOutcome,
    GameContext,
    Handle,
    Manifest,
    WaitOutcome,
)
from sim_ctrl.runner.cleanup import claim_digest, store_digest
from sim_ctrl.runner.model import JobOutcome, Result, RunOptions, Shutdown
from sim_ctrl.sim.report import validate_report
from sim_ctrl.store.base import JobStore

__all__ = [
    "CONTROL_KEY_BYTES",
    "JOB_ERRORS",
    "LOG_TAIL_LINES",
    "NAMESPACE_MAX",
    "REASON_MAX_CHARS",
    "REPORT_CONTAINER",
    "WAIT_SLICE_SECONDS",
    "Renderer",
    "collect_report",
    "game_namespace",
    "last_json_object",
    "render_game",
    "run_job",
]

log = logging.getLogger(__name__)

REPORT_CONTAINER = "run-game"
"""The container whose output ends with the game report (sim_ctrl/templates/README.md)."""
WAIT_SLICE_SECONDS = 0.1
"""Wall seconds per backend.wait call: how quickly a crash or an abort is noticed."""
LOG_TAIL_LINES = 4
"""Lines of a failed container's output quoted in the failure reason."""
REASON_MAX_CHARS = 1500
"""Longest failure reason stored (the logs hold the rest)."""
CONTROL_KEY_BYTES = 16
"""Random bytes of a game's refbox controller key (32 hex digits)."""
JOB_ERRORS = (TemplateError, UnknownTeamError)
"""The PermanentErrors that are the job's own (it can never render): they fail
the job at once; any other PermanentError is the runner's and costs one try."""
NAMESPACE_MAX = 63
"""DNS-1123 label length limit (Kubernetes namespaces)."""


class Renderer(Protocol):
    """What the controller needs of `sim_ctrl.jobs.render.TemplateRenderer`."""

    def render_manifests(
        self,
        param: TemplateParameter,
        *,
        namespace: str,
        job_name: str,
        game_seed: int,
        control_key: str,
    ) -> list[dict[str, Any]]: ...


class _Interrupted(Exception):
    pass


class _LeaseLost(Exception):
    pass


def game_namespace(job_name: str, attempt: int) -> str:
    """A DNS-1123 namespace for one try: `T:000007:A-vs-B`, try 2 -> `sim-t-000007-a-vs-b-2`.

    Names too long for 63 characters are cut and made unique with a hash.
    """
    base = "sim-" + (re.sub(r"[^a-z0-9]+", "-", job_name.lower()).strip("-") or "job")
    suffix = f"-{attempt}"
    if len(base) + len(suffix) > NAMESPACE_MAX:
        digest = hashlib.sha1(job_name.encode()).hexdigest()[:8]
        base = base[: NAMESPACE_MAX - len(suffix) - len(digest) - 1].rstrip("-") + "-" + digest
    return base + suffix


def render_game(renderer: Renderer, job: Job, namespace: str) -> tuple[list[Manifest], list[str]]:
    """All objects of the job's game and the union of its sufficient containers.

    Every call draws a new controller key (`secrets.token_hex`), the
    template variable `control_key` of every entry: each try of a game has
    its own, so a key seen in one try is worthless in the next.

    Raises:
        TemplateError: a template is missing or does not render, or the job
            has no manifests at all.
    """
    control_key = secrets.token_hex(CONTROL_KEY_BYTES)
    objects: list[Manifest] = []
    sufficient: list[str] = []
    for param in job.params.template_parameters:
        objects.extend(
            renderer.render_manifests(
                param,
                namespace=namespace,
                job_name=job.name,
                game_seed=job.seed,
                control_key=control_key,
            )
        )
        sufficient.extend(c for c in param.sufficient_containers if c not in sufficient)
    if not objects:
        raise TemplateError(f"job {job.name} has no manifests to run: re-create it")
    return objects, sufficient


def run_job(
    store: JobStore,
    claim: Claim,
    renderer: Renderer,
    backend: Backend,
    options: RunOptions,
    *,
    shutdown: Shutdown | None = None,
    claim_seconds: float = 0.0,
) -> JobOutcome:
    """Play one claimed job to its end and record the outcome in the store.

    Never raises for a failed game: the failure is recorded with
    `store.fail` and returned. The store must be usable from a second thread
    (the heartbeats); both stores are.

    Args:
        store: where the job was claimed.
        claim: the claim (job and token).
        renderer: renders the template parameters into Kubernetes objects.
        backend: runs the objects.
        options: timeouts, lease and heartbeat interval.
        shutdown: checked while the game runs; an abort fails the try as interrupted.
        claim_seconds: how long the claim took (reported in the timings).

    Returns:
        What happened, with the reason of a failed try and the timings.
    """
    job = claim.job
    namespace = game_namespace(job.name, job.tries)
    context = GameContext(
        job_name=job.name,
        namespace=namespace,
        claim=claim_digest(claim.token),
        runner=claim.worker,
        store=store_digest(store),
        tournament=job.tournament,
    )
    outcome = JobOutcome(job.name, job.tries, namespace, Result.LOST)
    timings = outcome.timings
    timings.claim = claim_seconds
    heartbeat = _Heartbeat(store, claim, options.lease_seconds, options.heartbeat_seconds)
    heartbeat.start()
    handle: Handle | None = None
    try:
        started = time.perf_counter()
        objects, sufficient = render_game(renderer, job, namespace)
        timings.render = time.perf_counter() - started
        if shutdown is not None and shutdown.abort_games.is_set():
            raise _Interrupted(shutdown.reason)

        started = time.perf_counter()
        handle = backend.launch(objects, context)
        timings.launch = time.perf_counter() - started

        started = time.perf_counter()
        waited = _wait_for_game(backend, handle, sufficient, options, shutdown, heartbeat)
        timings.game = time.perf_counter() - started

        started = time.perf_counter()
        report = collect_report(backend, handle, waited, sufficient, job)
        note_team_faults(backend, handle, waited, report, team_pods(objects))
        timings.collect = time.perf_counter() - started

        started = time.perf_counter()
        heartbeat.settle()
        stored = store.complete(job.name, claim.token, report)
        heartbeat.stop()  # the job is settled: no lease to keep during the teardown
        timings.store = time.perf_counter() - started
        if stored:
            outcome.result = Result.COMPLETED
        else:
            outcome.reason = "the claim was taken over before the report was stored"
            log.warning("%s: %s; report dropped", job.name, outcome.reason)
    except _LeaseLost:
        outcome.reason = "the lease was lost (another runner may have taken the job)"
        log.warning("%s: %s; game abandoned", job.name, outcome.reason)
    except StoreGoneError as error:
        outcome.reason = str(error)
        log.error("%s: game abandoned: %s", job.name, error)
    except _Interrupted as stop:
        outcome.interrupted = True
        _record_failure(
            store, claim, outcome, f"interrupted: the runner was stopped ({stop})", heartbeat
        )
    except Exception as error:
        permanent = isinstance(error, JOB_ERRORS)
        if permanent:
            reason = (
                f"permanent error (retrying cannot help; fix it and create the game again): {error}"
            )
        elif isinstance(error, PermanentError):
            reason = f"permanent error (of this runner; fix it, the job is retried): {error}"
        elif isinstance(error, TemporaryError):
            reason = str(error)
        else:
            log.exception("%s: unexpected error", job.name)
            reason = f"internal error: {type(error).__name__}: {error}"
        _record_failure(store, claim, outcome, reason, heartbeat, permanent=permanent)
    finally:
        if handle is not None:
            started = time.perf_counter()
            try:
                backend.teardown(handle)
            except Exception:
                log.exception("%s: teardown of %s failed", job.name, namespace)
            timings.teardown = time.perf_counter() - started
        heartbeat.stop()
    log.info(
        "%s (try %d): %s in %.2f s%s",
        job.name,
        job.tries,
        outcome.result,
        timings.game,
        f": {outcome.reason}" if outcome.reason else "",
    )
    return outcome


def _record_failure(
    store: JobStore,
    claim: Claim,
    outcome: JobOutcome,
    reason: str,
    heartbeat: _Heartbeat,
    *,
    permanent: bool = False,
) -> None:
    reason = _shorten(reason, REASON_MAX_CHARS)
    outcome.reason = reason
    started = time.perf_counter()
    heartbeat.settle()
    try:
        state = store.fail(claim.job.name, claim.token, reason, permanent=permanent)
    except StoreError as error:  # also StoreGoneError: nothing can be recorded
        log.error("%s: cannot record the failure (%s): %s", claim.job.name, reason, error)
        outcome.result = Result.LOST
        return
    finally:
        heartbeat.stop()
        outcome.timings.store = time.perf_counter() - started
    if state is None:
        outcome.result = Result.LOST
    elif state is JobState.FAILED:
        outcome.result = Result.FAILED
    else:
        outcome.result = Result.REQUEUED


def _wait_for_game(
    backend: Backend,
    handle: Handle,
    sufficient: list[str],
    options: RunOptions,
    shutdown: Shutdown | None,
    heartbeat: _Heartbeat,
) -> WaitOutcome:
    """Wait in short slices, so that a crash, an abort or a lost lease is noticed at once.

    Raises:
        TemporaryError: a container of the sim pod crashed, or the game timed out.
        StoreGoneError: the heartbeat found the store gone.
        _Interrupted, _LeaseLost.
    """
    deadline = time.monotonic() + options.game_timeout
    sim_pods: set[str] | None = None
    while True:
        remaining = deadline - time.monotonic()
        waited = backend.wait(handle, sufficient, max(0.0, min(WAIT_SLICE_SECONDS, remaining)))
        if waited.finished:
            return waited
        if sim_pods is None:
            sim_pods = _pods_of(waited, sufficient)
        crashed = [
            c
            for c in waited.containers
            if c.pod in sim_pods and c.state == "terminated" and c.exit_code not in (0, None)
        ]
        if crashed:
            raise TemporaryError(
                "the game's infrastructure failed: "
                + "; ".join(_describe(backend, handle, c) for c in crashed)
            )
        if shutdown is not None and shutdown.abort_games.is_set():
            raise _Interrupted(shutdown.reason)
        if heartbeat.lost.is_set():
            if heartbeat.gone is not None:
                raise heartbeat.gone
            raise _LeaseLost
        if remaining <= WAIT_SLICE_SECONDS:
            running = ", ".join(c.key for c in waited.containers if c.state == "running")
            raise TemporaryError(
                f"the game did not end within {options.game_timeout:g} s "
                f"(still running: {running or 'nothing'})"
            )


def _pods_of(waited: WaitOutcome, sufficient: list[str]) -> set[str]:
    """The pods holding sufficient containers: the sim pod, off limits for teams."""
    if not sufficient:
        return set()
    return {c.pod for c in waited.containers if c.key in sufficient or c.container in sufficient}


def collect_report(
    backend: Backend, handle: Handle, waited: WaitOutcome, sufficient: list[str], job: Job
) -> dict[str, Any]:
    """The game report from the run-game container's output, validated.

    The report is the last line of the output that parses as a JSON object;
    it must pass `validate_report` and be the report of this job's game
    (its teams and seed).

    Raises:
        TemporaryError: run-game failed, printed no report, or an invalid one.
    """
    candidates = [c for c in waited.containers if c.container == REPORT_CONTAINER] or [
        c for c in waited.containers if c.key in sufficient or c.container in sufficient
    ]
    if not candidates:
        raise TemporaryError(f"no {REPORT_CONTAINER} container in the game to read a report from")
    source = candidates[0]
    problems = [
        _describe(backend, handle, c)
        for c in waited.containers
        if c.pod == source.pod and c.state == "terminated" and c.exit_code not in (0, None)
    ]
    if problems:
        raise TemporaryError("the game's infrastructure failed: " + "; ".join(problems))
    output = backend.logs(handle, source.pod, source.container)
    report = last_json_object(output)
    if report is None:
        raise TemporaryError(
            f"{source.key} printed no game report; its output ends: {_tail(output)!r}"
        )
    try:
        validate_report(report)
    except ValueError as error:
        raise TemporaryError(f"{source.key} printed an invalid report: {error}") from error
    expected = [job.team_cyan, "" if job.team_magenta in ("", "none") else job.team_magenta]
    if report.get("teams") != expected or report.get("seed") != job.seed:
        raise TemporaryError(
            f"{source.key} printed the report of another game: teams {report.get('teams')} "
            f"seed {report.get('seed')}, expected teams {expected} seed {job.seed}"
        )
    return report


TEAM_COLOR_LABEL = "sim-ctrl/team-color"
"""The label the templates put on a team's pods (cyan / magenta)."""
AGENT_FAULTS = ("CRASHED", "TIMEOUT", "DISCONNECTED", "MISSING")


def team_pods(objects: list[Manifest]) -> dict[str, str]:
    """Pod name -> team colour (CYAN / MAGENTA), from the pods' team-color label."""
    pods: dict[str, str] = {}
    for obj in objects:
        meta = obj.get("metadata") or {}
        colour = str((meta.get("labels") or {}).get(TEAM_COLOR_LABEL, "")).upper()
        if obj.get("kind") == "Pod" and colour in ("CYAN", "MAGENTA"):
            pods[str(meta.get("name", ""))] = colour
    return pods


def note_team_faults(
    backend: Backend,
    handle: Handle,
    waited: WaitOutcome,
    report: dict[str, Any],
    pods: dict[str, str],
) -> None:
    """Add to the report's agent message, for every team whose agent did not end
    OK (it never connected, crashed, hung), how each of its containers ended and
    the last lines of its output: the job's record then says why a team was
    MISSING without --retain-logs (print-job-info shows it)."""
    for colour, agent in (report.get("agents") or {}).items():
        if not isinstance(agent, dict) or agent.get("status") not in AGENT_FAULTS:
            continue
        notes = []
        for container in waited.containers:
            if pods.get(container.pod) != colour:
                continue
            try:
                tail = _tail(backend.logs(handle, container.pod, container.container))
            except Exception as error:  # the logs are a courtesy, as in _describe
                tail = f"(no logs: {error})"
            code = f" with code {container.exit_code}" if container.exit_code is not None else ""
            notes.append(f"{container.key} {container.state}{code}: {tail}")
        if notes:
            message = str(agent.get("message") or "").rstrip(".; ")
            agent["message"] = _shorten(
                "; ".join([*([message] if message else []), *notes]), REASON_MAX_CHARS
            )


def last_json_object(output: str) -> dict[str, Any] | None:
    """The last line of `output` that parses as a JSON object."""
    for line in reversed(output.splitlines()):
        line = line.strip()
        if not line.startswith("{"):
            continue
        try:
            value = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(value, dict):
            return value
    return None


def _describe(backend: Backend, handle: Handle, container: ContainerOutcome) -> str:
    try:
        tail = _tail(backend.logs(handle, container.pod, container.container))
    except Exception as error:  # the logs are a courtesy; the exit code is the news
        tail = f"(no logs: {error})"
    return (
        f"{container.key} exited with code {container.exit_code}"
        f"{f' ({container.reason})' if container.reason else ''}: {tail}"
    )


def _tail(output: str) -> str:
    lines = [line for line in output.strip().splitlines() if line.strip()]
    return _shorten(" | ".join(lines[-LOG_TAIL_LINES:]), 400) if lines else "(no output)"


def _shorten(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _Heartbeat(threading.Thread):
    """Extends the claim's lease every `interval` wall seconds until stopped.

    A store error is logged and retried at the next beat (the lease is long
    enough for a few misses); a refused heartbeat means the claim is gone:
    `lost` is set and the game is abandoned. So it is when the store itself
    is gone (`StoreGoneError`, kept in `gone`).

    `run_job` calls `settle` just before it records the job's outcome
    (complete or fail) and `stop` right after, before the teardown: a beat
    that reaches the store after the outcome is refused (the job is no longer
    running under this claim), and that refusal is the outcome, not a lost
    claim. (Beating on through the teardown made such refusals warn "the claim
    is no longer ours" for games that were completed.)
    """

    def __init__(self, store: JobStore, claim: Claim, lease: float, interval: float):
        super().__init__(name=f"heartbeat {claim.job.name}", daemon=True)
        self.store = store
        self.claim = claim
        self.lease = lease
        self.interval = interval
        self.lost = threading.Event()
        self.gone: StoreGoneError | None = None
        self._stopped = threading.Event()
        self._settling = threading.Event()

    def run(self) -> None:
        while not self._stopped.wait(self.interval) and not self._settling.is_set():
            try:
                alive = self.store.heartbeat(self.claim.job.name, self.claim.token, self.lease)
            except StoreGoneError as error:
                log.error("%s: %s", self.claim.job.name, error)
                self.gone = error
                self.lost.set()
                return
            except StoreError as error:
                log.warning("%s: heartbeat failed: %s", self.claim.job.name, error)
                continue
            if not alive:
                if not self._settling.is_set():  # else: our own complete or fail came first
                    log.warning("%s: the claim is no longer ours", self.claim.job.name)
                    self.lost.set()
                return

    def settle(self) -> None:
        """The job's outcome is about to be recorded: a refused beat from now on ends
        the beats without calling the claim lost."""
        self._settling.set()

    def stop(self) -> None:
        self._stopped.set()
        if self.is_alive() and self is not threading.current_thread():
            self.join()
