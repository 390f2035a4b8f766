"""run-sim-jobs end to end on the local backend: a whole tournament, a runner
killed with SIGKILL mid-game, a refbox that crashes, a store deleted mid-game,
stopping with SIGINT.

The command runs in process through typer's CliRunner, or as the console
script in a subprocess where a signal must hit it. Games are shortened in a
copy of the shipped templates (the refbox gets a `--rule`); a crashing
refbox is the same copy with a setting the refbox refuses. Processes a
test's runner leaves behind (found by SIM_CTRL_NAMESPACE and SIM_CTRL_RUNNER,
so that other test runs on the machine are left alone) are killed at the
end of the test.
"""

from __future__ import annotations

import contextlib
import io
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from sim_ctrl.agents import AGENTS
from sim_ctrl.cli.run import run_sim_jobs
from sim_ctrl.jobs.model import JobState
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.jobs.tournament import create_sim_job, create_tournament
from sim_ctrl.results.standings import standings
from sim_ctrl.runner.backends.local import WORKDIR_PREFIX
from sim_ctrl.runner.controller import JobOutcome, ProgressUpdate, Result, Shutdown
from sim_ctrl.runner.progress import ProgressLine, format_duration
from sim_ctrl.sim.report import validate_report
from sim_ctrl.store.base import JobStore, open_store
from sim_ctrl.testing import runner_game_processes, templates_copy

RUN_SIM_JOBS = Path(sys.executable).parent / "run-sim-jobs"
WAIT = 60.0
"""Wall seconds any wait of a test may take."""

app = typer.Typer()
app.command()(run_sim_jobs)
cli = CliRunner()


def leftovers(namespace_prefix: str, *runners: subprocess.Popen[str]) -> list[int]:
    """Pids of processes that `runners` started for games whose namespace starts with
    the prefix (by their SIM_CTRL_NAMESPACE and SIM_CTRL_RUNNER: other test runs on
    the machine play games of the same names)."""
    return runner_game_processes(*(r.pid for r in runners), namespace_prefix=namespace_prefix)


def kill_leftovers(namespace_prefix: str, *runners: subprocess.Popen[str]) -> None:
    """Kill them and wait until they are gone, so the next test starts clean."""
    for pid in leftovers(namespace_prefix, *runners):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGKILL)
    deadline = time.monotonic() + WAIT
    while leftovers(namespace_prefix, *runners) and time.monotonic() < deadline:
        time.sleep(0.05)


def wait_for(predicate, what: str):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + WAIT
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def remove_sqlite(path: Path) -> None:
    for suffix in ("", "-wal", "-shm"):
        Path(f"{path}{suffix}").unlink(missing_ok=True)


def work_folders(tmp_path: Path) -> list[Path]:
    """The local backend's temporary work folders (runner_process sets TMPDIR)."""
    return sorted(tmp_path.glob(f"{WORKDIR_PREFIX}*"))


def runner_process(db: str, templates: Path, tmp_path: Path, *args: str) -> subprocess.Popen[str]:
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    env.pop("SIM_CTRL_DB", None)
    return subprocess.Popen(
        [str(RUN_SIM_JOBS), "--db", db, "--templates", str(templates), *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def stop(process: subprocess.Popen[str]) -> None:
    process.kill()
    process.communicate(timeout=WAIT)


class Output:
    """Collects a process's output while it runs, so a test can wait for a line."""

    def __init__(self, process: subprocess.Popen[str]):
        assert process.stdout is not None
        self.process = process
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._read, args=(process.stdout,), daemon=True)
        self._thread.start()

    def _read(self, stream: io.TextIOBase) -> None:
        with stream:
            for line in stream:
                self.lines.append(line)

    @property
    def text(self) -> str:
        return "".join(self.lines)

    def wait_for(self, text: str) -> None:
        wait_for(lambda: text in self.text, f"{text!r} in the output")

    def finish(self) -> str:
        """Wait for the process to end; all its output."""
        self.process.wait(timeout=WAIT)
        self._thread.join(WAIT)
        return self.text

    def kill(self) -> None:
        self.process.kill()
        self.process.wait(timeout=WAIT)
        self._thread.join(WAIT)


# ---- the tournament ------------------------------------------------------------------
def test_a_tournament_of_three_teams_runs_to_completion_with_one_report_per_game(
    tmp_path: Path, db: str, store: JobStore
) -> None:
    usable = [team for team in ("greedy", "pddl", "idle") if team in AGENTS]
    templates = templates_copy(
        tmp_path, ["--rule", "production_time=300"], extra_teams=3 - len(usable)
    )
    teams = [*usable, *(f"greedy{n}" for n in range(2, 2 + 3 - len(usable)))]
    jobs = create_tournament(store, TemplateRenderer(templates), "E2E", teams, 1, seed=3)
    assert len(jobs) == 6

    result = cli.invoke(
        app, ["--db", db, "--templates", str(templates), "--parallel", "2", "--tournament", "E2E"]
    )

    assert result.exit_code == 0, result.output
    assert "6 done, 0 failed, 0 remaining" in result.output
    assert "6 completed, 0 requeued, 0 failed, 0 lost in the store (6 jobs, 6 tries)" in (
        result.output
    )
    stored = store.list_jobs("E2E")
    assert [job.status for job in stored] == [JobState.COMPLETED] * 6
    assert all(job.tries == 1 and not job.failures for job in stored)
    reports = store.reports("E2E")
    assert sorted(reports) == sorted(job.name for job in jobs)
    for job in stored:
        report = reports[job.name]
        validate_report(report)
        assert report["teams"] == [job.team_cyan, job.team_magenta]
        assert report["seed"] == job.seed
        assert report["rules"]["production_time"] == 300
    # The standings are those of the stored reports.
    wins: Counter[str] = Counter()
    points: Counter[str] = Counter()
    for job in stored:
        report = reports[job.name]
        for index, team in enumerate((job.team_cyan, job.team_magenta)):
            points[team] += report["total-points"][index]
            wins[team] += report["winner"] == ("CYAN", "MAGENTA")[index]
    table = {line.team: line for line in standings(stored, reports)}
    assert set(table) == set(teams)
    for team in teams:
        assert table[team].games == 4
        assert (table[team].wins, table[team].points_for) == (wins[team], points[team])


def test_run_at_most_claims_only_that_many(tmp_path: Path, db: str, store: JobStore) -> None:
    templates = templates_copy(tmp_path, ["--rule", "production_time=60", "--rule", "overtime=0"])
    create_tournament(store, TemplateRenderer(templates), "T", ["greedy", "idle"], 1, seed=1)
    result = cli.invoke(app, ["--db", db, "--templates", str(templates), "--run-at-most", "1"])
    assert result.exit_code == 0, result.output
    assert store.counts("T")[JobState.COMPLETED] == 1
    assert store.counts("T")[JobState.PENDING] == 1


# ---- failures ------------------------------------------------------------------------
def test_a_crashing_refbox_is_retried_and_failed_after_three_tries_with_the_reasons(
    tmp_path: Path, db: str, store: JobStore
) -> None:
    templates = templates_copy(tmp_path, ["--time-mode", "bogus"])
    job = create_sim_job(store, TemplateRenderer(templates), "T", "greedy", "idle", seed=2)

    result = cli.invoke(
        app, ["--db", db, "--templates", str(templates), "--include-recently-failed"]
    )

    assert result.exit_code == 1, result.output
    # The summary is the store's: one job, failed, after three tries.
    assert "0 completed, 0 requeued, 1 failed, 0 lost in the store (1 jobs, 3 tries)" in (
        result.output
    )
    failed = store.get(job.name)
    assert failed is not None and failed.status is JobState.FAILED and failed.tries == 3
    assert [f.attempt for f in failed.failures] == [1, 2, 3]
    for failure in failed.failures:
        assert "rcll-sim/refbox exited with code 2" in failure.reason
        assert "time_mode must be lockstep or realtime" in failure.reason
    assert store.report(job.name) is None


def test_a_runner_killed_mid_game_leaves_nothing_and_is_taken_over_after_the_lease(
    tmp_path: Path, db: str, store: JobStore
) -> None:
    templates = templates_copy(tmp_path, [])
    # The first try is a realtime game of 15 minutes: it can end only with its runner.
    endless = templates_copy(tmp_path / "endless", ["--time-mode", "realtime"])
    job = create_sim_job(store, TemplateRenderer(templates), "T", "greedy", "greedy", seed=4)
    lease = ["--lease-seconds", "2", "--heartbeat-seconds", "0.3", "--include-recently-failed"]
    first_try = "sim-t-000001-greedy-vs-greedy-1"
    first = runner_process(db, endless, tmp_path, *lease, "--worker", "first")
    second: subprocess.Popen[str] | None = None
    try:
        wait_for(lambda: len(leftovers(first_try, first)) >= 4, "the first try's game")
        assert work_folders(tmp_path), "the game's work folder"
        running = store.get(job.name)
        assert running is not None and running.status is JobState.RUNNING
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=WAIT)
        # The game's processes (refbox, run-game, the agents) end with their runner.
        wait_for(lambda: not leftovers(first_try, first), "the killed runner's game to end")

        second = runner_process(db, templates, tmp_path, *lease, "--worker", "second")
        output, _ = second.communicate(timeout=WAIT)
    finally:
        stop(first)
        if second is not None:
            stop(second)
        kill_leftovers("sim-t-000001-greedy-vs-greedy-", first, *([second] if second else []))

    assert second.returncode == 0, output
    assert not work_folders(tmp_path), "the next runner removes the dead runner's work folder"
    done = store.get(job.name)
    assert done is not None and done.status is JobState.COMPLETED and done.tries == 2
    assert len(done.failures) == 1
    assert done.failures[0].reason.startswith("lease expired (runner first")
    assert list(store.reports("T")) == [job.name]
    report = store.report(job.name)
    assert report is not None
    validate_report(report)


@pytest.mark.parametrize("replaced", [False, True])
def test_run_sim_jobs_stops_with_an_error_when_its_store_is_deleted_mid_game(
    tmp_path: Path, replaced: bool
) -> None:
    path = tmp_path / "jobs.sqlite"
    db = f"sqlite:///{path}"
    templates = templates_copy(tmp_path, ["--time-mode", "realtime"])  # 15 minutes: long enough
    store = open_store(db)
    job = create_sim_job(store, TemplateRenderer(templates), "T", "greedy", "idle", seed=3)
    store.close()
    prefix = "sim-t-000001-greedy-vs-idle-"
    lease = ["--lease-seconds", "5", "--heartbeat-seconds", "0.3", "--no-progress"]
    runner = runner_process(db, templates, tmp_path, *lease)
    try:

        def claimed() -> bool:
            with_store = open_store(db, create=False)
            try:
                got = with_store.get(job.name)
            finally:
                with_store.close()
            return got is not None and got.status is JobState.RUNNING

        wait_for(lambda: claimed() and leftovers(prefix, runner), "the game to run")
        remove_sqlite(path)
        if replaced:  # e.g. a new create-tournament at the same path
            new = open_store(db)
            create_sim_job(new, TemplateRenderer(templates), "T", "greedy", "idle", seed=3)
            new.close()
        output, _ = runner.communicate(timeout=WAIT)
    finally:
        runner.kill()
        runner.communicate(timeout=WAIT)
        kill_leftovers(prefix, runner)

    assert runner.returncode == 1, output
    what = "replaced by another file" if replaced else "deleted"
    assert f"jobs.sqlite was {what} while this process used it" in output, output
    assert "run-sim-jobs: error:" in output, output
    assert "Traceback" not in output, output
    assert not leftovers(prefix, runner)  # the game was torn down
    if replaced:
        new = open_store(db)
        again = new.get(job.name)
        new.close()
        assert again is not None and again.status is JobState.PENDING and again.tries == 0


@pytest.mark.parametrize("signals", [1, 2])
def test_sigint_stops_claiming_and_a_second_one_requeues_the_running_game(
    tmp_path: Path, db: str, store: JobStore, signals: int
) -> None:
    # One SIGINT lets the game finish: a realtime one of 3 wall seconds (a lockstep game
    # may end before the signal, and the runner would claim the next); after two it is
    # aborted, so it is a realtime game of 15 minutes that cannot end on its own first.
    refbox_args = ["--time-mode", "realtime"]
    if signals == 1:
        refbox_args += ["--time-scale", "100", "--rule", "production_time=300"]
    templates = templates_copy(tmp_path, refbox_args)
    first, second = create_tournament(
        store, TemplateRenderer(templates), "T", ["greedy", "idle"], 1, seed=1
    )
    runner = runner_process(db, templates, tmp_path)
    collected = Output(runner)
    try:
        # The job must be claimed by this runner (not merely processes seen)
        # before the signal, or it could land while the runner still imports.
        wait_for(
            lambda: (
                (job := store.get(first.name)) is not None
                and job.status is JobState.RUNNING
                and leftovers("sim-t-000001-", runner)
            ),
            "the first game",
        )
        # Each signal only once the runner has handled the one before: two that
        # arrive before a busy runner is scheduled are delivered as one.
        runner.send_signal(signal.SIGINT)
        collected.wait_for("claiming no more jobs")
        if signals == 2:
            runner.send_signal(signal.SIGINT)
        output = collected.finish()
    finally:
        collected.kill()
        kill_leftovers("sim-t-00000", runner)

    assert runner.returncode == 130, output
    assert "claiming no more jobs" in output
    played = store.get(first.name)
    untouched = store.get(second.name)
    assert played is not None and untouched is not None
    assert untouched.status is JobState.PENDING and untouched.tries == 0
    if signals == 1:
        assert played.status is JobState.COMPLETED
    else:
        assert "aborting the running games" in output
        assert played.status is JobState.PENDING
        assert played.failures[0].reason.startswith("interrupted")
    assert not leftovers("sim-t-00000", runner)


def test_an_unknown_backend_is_a_clear_error(tmp_path: Path, db: str) -> None:
    result = cli.invoke(app, ["--db", db, "--backend", "podman"])
    assert result.exit_code == 2
    assert "unknown backend 'podman'" in result.output
    assert "kubernetes" in result.output


def test_a_db_with_no_store_there_is_an_error_and_creates_nothing(tmp_path: Path) -> None:
    missing = tmp_path / "typo" / "jobs.sqlite"
    for url in (str(missing), f"sqlite:///{missing}"):
        result = cli.invoke(app, ["--db", url, "--no-progress"])
        assert result.exit_code == 2, result.output
        assert "run-sim-jobs: no job store at" in result.stderr
        assert "Traceback" not in result.output
    assert not missing.exists() and not missing.parent.exists()


def test_an_unknown_tournament_is_an_error_that_lists_the_known_ones(
    tmp_path: Path, db: str, store: JobStore
) -> None:
    templates = templates_copy(tmp_path, [])
    renderer = TemplateRenderer(templates)
    create_tournament(store, renderer, "Cup", ["greedy", "idle"], 1, seed=1)
    create_sim_job(store, renderer, "Test", "greedy", "idle", seed=2)
    args = ["--db", db, "--templates", str(templates), "--no-progress"]
    result = cli.invoke(app, [*args, "--tournament", "Nope"])
    assert result.exit_code == 2, result.output
    assert "run-sim-jobs: unknown tournament 'Nope'; tournaments: Cup, Test" in result.stderr
    assert all(job.tries == 0 for job in store.list_jobs())
    assert store.counts()[JobState.PENDING] == 3


# ---- progress -------------------------------------------------------------------------
def update(last: JobOutcome | None = None) -> ProgressUpdate:
    return ProgressUpdate(
        done=3, failed=1, remaining=2, running=1, elapsed=65.0, eta_seconds=3725.0, last=last
    )


def test_the_progress_line_counts_and_estimates() -> None:
    assert format_duration(None) == "?"
    assert format_duration(65) == "1:05"
    assert format_duration(3725) == "1:02:05"
    stream = io.StringIO()
    line = ProgressLine(stream)  # not a TTY: a line per update
    line(update(JobOutcome("T:000004:A-vs-B", 2, "ns", Result.REQUEUED, "refbox crashed")))
    assert stream.getvalue() == (
        "3 done, 1 failed, 2 remaining (1 running) | 1:05 elapsed, ETA 1:02:05"
        " | T:000004:A-vs-B try 2: requeued: refbox crashed\n"
    )


def test_on_a_terminal_the_line_is_redrawn_in_place() -> None:
    stream = io.StringIO()
    line = ProgressLine(stream, in_place=True)
    line(update())
    line(update())
    line.message("SIGINT")
    line.close()
    text = stream.getvalue()
    assert text.count("\r") == 2 and text.endswith("\nSIGINT\n")


def test_shutdown_escalates() -> None:
    shutdown = Shutdown()
    assert shutdown.request("SIGINT") == 1
    assert shutdown.stop_claiming.is_set() and not shutdown.abort_games.is_set()
    assert shutdown.request("SIGTERM") == 2
    assert shutdown.abort_games.is_set() and shutdown.reason == "SIGTERM"
