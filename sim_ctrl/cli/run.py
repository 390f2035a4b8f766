"""`run-sim-jobs` (also `sim-ctrl run-sim-jobs`): play the queued games (README.md).

Parses the options, builds the renderer and the backend, calls
`sim_ctrl.runner.controller.run_sim_jobs`, shows a progress line on stderr
and exits with its code: 0 every claimed job is completed, 1 some job is
not (requeued, failed or lost; `print-job-info` says why), the store failed,
or it was deleted or replaced while the run used it, 2 bad input (a --db
with no store there, an unknown --tournament, a bad option), 130
interrupted. The closing summary is read from the store: the state of each
job this run claimed. SIGINT/SIGTERM once: no more claims, the running
games finish; twice: the running games are aborted, and each aborted try
counts as failed (the job is requeued while it has tries left, else failed;
`requeue-jobs` sends failed jobs back). Teardown always runs.
"""

from __future__ import annotations

import json
import logging
import os
import signal
from pathlib import Path
from types import FrameType
from typing import Annotated, Any

import typer

from sim_ctrl.cli.app import console_command, documented, quiet, say
from sim_ctrl.cli.options import (
    BackendOption,
    DbOption,
    FormatOption,
    OutputFormat,
    TemplatesOption,
    resolve_db,
    resolve_templates,
)
from sim_ctrl.config import (
    CPU_PLACEMENT,
    ENV_CPU_PLACEMENT,
    ENV_IMAGE_PULL_SECRETS,
    ENV_IMAGE_TAG,
    ENV_KUBE_CONTEXT,
    ENV_KUBE_UNSCHEDULABLE_SECONDS,
    ENV_LOGS,
    ENV_PARALLEL,
    ENV_RETAIN_LOGS,
    ENV_RUN_AT_MOST,
    ENV_TOURNAMENT,
    ENV_WORKER,
    GAME_TIMEOUT_SECONDS,
    HEARTBEAT_SECONDS,
    KUBE_UNSCHEDULABLE_SECONDS,
    LEASE_SECONDS,
    RETRY_BACKOFF_SECONDS,
    default_logs_dir,
)
from sim_ctrl.errors import PermanentError, SimCtrlError
from sim_ctrl.runner import controller
from sim_ctrl.runner.backends.base import Backend
from sim_ctrl.runner.controller import (
    BackendFactory,
    RunOptions,
    RunSummary,
    Shutdown,
    default_worker_name,
)
from sim_ctrl.runner.progress import ProgressLine

log = logging.getLogger(__name__)

EXIT_BAD_INPUT = 2


def make_backend_factory(
    name: str,
    logs_dir: Path | None,
    *,
    kube_context: str | None = None,
    image_pull_secrets: tuple[str, ...] = (),
    unschedulable_seconds: float = KUBE_UNSCHEDULABLE_SECONDS,
    cpu_placement: str | None = None,
) -> BackendFactory:
    """A factory of the named backend (`cpu_placement`: the local and docker backends').

    Raises:
        typer.BadParameter: an unknown backend, or one that is not available yet.
    """
    if name == "local":
        from sim_ctrl.runner.backends.local import LocalBackend

        def local() -> Backend:
            return LocalBackend(logs_dir, cpu_placement=cpu_placement)

        return local
    if name == "kubernetes":
        from sim_ctrl.runner.backends.kubernetes import KubernetesBackend, KubeSettings

        settings = KubeSettings(
            context=kube_context or os.environ.get(ENV_KUBE_CONTEXT) or None,
            pull_secrets=image_pull_secrets
            or tuple(os.environ.get(ENV_IMAGE_PULL_SECRETS, "").replace(",", " ").split()),
            unschedulable_seconds=unschedulable_seconds,
        )

        def kube() -> Backend:
            return KubernetesBackend(logs_dir, settings)

        return kube
    if name == "docker":
        from sim_ctrl.runner.backends.docker import DockerBackend

        def in_docker() -> Backend:
            return DockerBackend(
                logs_dir=logs_dir,
                image_tag=os.environ.get(ENV_IMAGE_TAG),
                cpu_placement=cpu_placement,
            )

        return in_docker
    raise typer.BadParameter(
        f"unknown backend {name!r}; choose local, docker or kubernetes",
        param_hint="--backend",
    )


@documented(
    exit_codes={
        0: "every claimed game completed (or there was nothing to do)",
        1: "a try failed (the job is requeued or failed; print-job-info says why), "
        "or the store failed",
        2: "bad input: no store at --db, an unknown --tournament, a bad option",
        130: "interrupted (SIGINT/SIGTERM)",
    },
    examples=[
        "run-sim-jobs --tournament Cup --parallel 2",
        "run-sim-jobs -t Cup --run-at-most 1 --retain-logs --format json",
    ],
    notes="Ctrl-C once: no more claims, the running games finish; twice: they are aborted "
    "and each aborted try counts as failed.",
)
def run_sim_jobs(
    tournament: Annotated[
        str | None,
        typer.Option(
            "--tournament",
            "-t",
            envvar=ENV_TOURNAMENT,
            help="Only jobs of this tournament (default: any).",
            show_default=False,
        ),
    ] = None,
    parallel: Annotated[
        int, typer.Option(envvar=ENV_PARALLEL, min=1, help="Games at the same time.")
    ] = 1,
    run_at_most: Annotated[
        int | None,
        typer.Option(
            envvar=ENV_RUN_AT_MOST, min=1, help="Claim at most this many jobs, then stop."
        ),
    ] = None,
    retain_logs: Annotated[
        bool,
        typer.Option(
            envvar=ENV_RETAIN_LOGS, help="Keep every container's output under --logs-basedir."
        ),
    ] = False,
    logs_basedir: Annotated[
        Path | None,
        typer.Option(
            envvar=ENV_LOGS,
            help="Where --retain-logs keeps logs, one folder per game "
            "(default: the user data folder).",
            show_default=False,
        ),
    ] = None,
    include_recently_failed: Annotated[
        bool,
        typer.Option(help="Retry failed tries at once instead of after the retry backoff."),
    ] = False,
    backend: BackendOption = "local",
    db: DbOption = None,
    templates: TemplatesOption = None,
    game_timeout: Annotated[
        float, typer.Option(min=0.1, help="Wall seconds a game may take before the try fails.")
    ] = GAME_TIMEOUT_SECONDS,
    lease_seconds: Annotated[
        float,
        typer.Option(
            envvar="SIM_CTRL_LEASE_SECONDS",
            min=0.1,
            help="Wall seconds a claim lasts without a heartbeat; then another runner "
            "may take the job.",
        ),
    ] = LEASE_SECONDS,
    heartbeat_seconds: Annotated[
        float,
        typer.Option(
            envvar="SIM_CTRL_HEARTBEAT_SECONDS",
            min=0.01,
            help="Wall seconds between heartbeats.",
        ),
    ] = HEARTBEAT_SECONDS,
    retry_backoff_seconds: Annotated[
        float,
        typer.Option(
            envvar="SIM_CTRL_RETRY_BACKOFF_SECONDS",
            min=0.0,
            help="Wall seconds before a failed job is tried again.",
        ),
    ] = RETRY_BACKOFF_SECONDS,
    worker: Annotated[
        str | None,
        typer.Option(
            envvar=ENV_WORKER,
            help="This runner's name in the store (default: HOST-PID).",
            show_default=False,
        ),
    ] = None,
    kube_context: Annotated[
        str | None,
        typer.Option(
            envvar=ENV_KUBE_CONTEXT,
            help="--backend kubernetes: the kubeconfig context (the file is KUBECONFIG's; "
            "inside the cluster the pod's service account is used).",
            show_default=False,
        ),
    ] = None,
    image_pull_secret: Annotated[
        list[str] | None,
        typer.Option(
            envvar=ENV_IMAGE_PULL_SECRETS,
            help="--backend kubernetes: a Secret of the runner's namespace copied into every "
            "game namespace for pulling images (repeatable).",
            show_default=False,
        ),
    ] = None,
    unschedulable_seconds: Annotated[
        float,
        typer.Option(
            envvar=ENV_KUBE_UNSCHEDULABLE_SECONDS,
            min=0.0,
            help="--backend kubernetes: wall seconds a game pod may stay Unschedulable "
            "before the try fails (and the job is retried).",
        ),
    ] = KUBE_UNSCHEDULABLE_SECONDS,
    cpu_placement: Annotated[
        str,
        typer.Option(
            envvar=ENV_CPU_PLACEMENT,
            metavar="[auto|off]",
            help="auto: run all processes of a lockstep game on one CPU (its rounds run "
            "in turns, and on two CPUs every message wakes the other one up), this run's "
            "games spread over the CPUs it may use; realtime games are not placed. off: "
            "leave it to the OS: when two runners or other heavy work share the machine "
            "(or give each runner its own CPUs with taskset). Local and docker backends.",
        ),
    ] = CPU_PLACEMENT,
    progress: Annotated[bool, typer.Option(help="Show the progress line on stderr.")] = True,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log debug output.")] = False,
    output: FormatOption = OutputFormat.TABLE,
) -> None:
    """Play queued games until none is left: claim, run, store the report."""
    if verbose:
        logging.getLogger().setLevel(logging.DEBUG)
    from sim_ctrl.jobs.render import TemplateRenderer

    logs_dir = (logs_basedir or default_logs_dir()) if retain_logs else None
    if logs_basedir is not None and not retain_logs:
        typer.echo("run-sim-jobs: --logs-basedir has no effect without --retain-logs", err=True)
    from sim_ctrl.runner.placement import placement_mode

    try:
        cpu_placement = placement_mode(cpu_placement)
    except ValueError as error:
        raise typer.BadParameter(str(error), param_hint="--cpu-placement") from error
    factory = make_backend_factory(
        backend,
        logs_dir,
        kube_context=kube_context,
        image_pull_secrets=tuple(image_pull_secret or ()),
        unschedulable_seconds=unschedulable_seconds,
        cpu_placement=cpu_placement,
    )
    try:
        options = RunOptions(
            tournament=tournament,
            parallel=parallel,
            run_at_most=run_at_most,
            retain_logs=retain_logs,
            logs_basedir=logs_dir,
            include_recently_failed=include_recently_failed,
            lease_seconds=lease_seconds,
            heartbeat_seconds=heartbeat_seconds,
            retry_backoff_seconds=retry_backoff_seconds,
            game_timeout=game_timeout,
            worker=worker or default_worker_name(),
        )
    except ValueError as error:
        raise typer.BadParameter(str(error)) from error
    try:
        renderer = TemplateRenderer(resolve_templates(templates))
    except SimCtrlError as error:
        raise typer.BadParameter(str(error), param_hint="--templates") from error

    line = ProgressLine() if progress and not quiet() else None
    shutdown = Shutdown()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        level = shutdown.request(name)
        text = (
            f"run-sim-jobs: {name}: claiming no more jobs; the running games finish "
            "(again to abort them)"
            if level == 1
            else f"run-sim-jobs: {name}: aborting the running games; each aborted try "
            "counts as failed (requeued while tries remain)"
        )
        if line is not None:
            line.message(text)
        else:
            typer.echo(text, err=True)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        summary = controller.run_sim_jobs(
            resolve_db(db), renderer, factory, options, line, shutdown
        )
    except PermanentError as error:  # no store at --db, an unknown --tournament
        typer.echo(f"run-sim-jobs: {error}", err=True)
        raise typer.Exit(EXIT_BAD_INPUT) from error
    except SimCtrlError as error:
        typer.echo(f"run-sim-jobs: {error}", err=True)
        raise typer.Exit(1) from error
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if line is not None:
            line.close()
    if output is OutputFormat.JSON:
        typer.echo(json.dumps(summary_doc(summary, logs_dir), indent=1))
    else:
        typer.echo(summary_text(summary), err=True)
        if logs_dir is not None:
            say(f"run-sim-jobs: logs in {logs_dir}", err=True)
    raise typer.Exit(summary.exit_code)


def summary_text(summary: RunSummary) -> str:
    """The closing line: the store's view of the jobs this run claimed."""
    timing = f"in {summary.wall_seconds:.1f} s"
    if summary.completed and summary.wall_seconds:  # no rate of nothing (an abort, no jobs)
        timing += f" ({summary.completed / summary.wall_seconds * 3600:.0f} games/h)"
    if summary.store_error:
        text = (
            f"run-sim-jobs: {summary.claimed} tries {timing}; the store could not be read "
            f"for the summary: {summary.store_error}"
        )
    else:
        cancelled = f", {summary.cancelled} cancelled" if summary.cancelled else ""
        text = (
            f"run-sim-jobs: {summary.completed} completed, {summary.requeued} requeued, "
            f"{summary.failed} failed, {summary.lost} lost{cancelled} in the store "
            f"({len(summary.jobs)} jobs, {summary.claimed} tries) {timing}"
        )
    if summary.interrupted:
        text += "; interrupted"
    for error in dict.fromkeys(summary.errors):
        text += f"\nrun-sim-jobs: error: {error}"
    return text


def summary_doc(summary: RunSummary, logs_dir: Path | None) -> dict[str, Any]:
    """What `--format json` prints on stdout: the closing summary (the store's view of the
    jobs this run claimed, `states`) and every try's outcome as the runner saw it."""
    hours = summary.wall_seconds / 3600
    return {
        "completed": summary.completed,
        "requeued": summary.requeued,
        "failed": summary.failed,
        "lost": summary.lost,
        "cancelled": summary.cancelled,
        "states": {name: str(state) if state else None for name, state in summary.jobs.items()},
        "store_error": summary.store_error or None,
        "interrupted": summary.interrupted,
        "wall_seconds": round(summary.wall_seconds, 3),
        "games_per_hour": round(summary.completed / hours) if summary.completed and hours else None,
        "errors": list(summary.errors),
        "jobs": [
            {"job": o.job_name, "try": o.attempt, "result": str(o.result), "reason": o.reason}
            for o in summary.outcomes
        ],
        "logs": str(logs_dir) if logs_dir is not None else None,
        "exit_code": summary.exit_code,
    }


run_sim_jobs_app, run_sim_jobs_main = console_command(run_sim_jobs, "run-sim-jobs")
