"""sim_ctrl.lifeline with real processes: a game's process ends when its runner dies.

A "runner" here is a small Python process that starts a child the way the
local backend does (own session, `parent_death_hook`, `SIM_CTRL_RUNNER` in
its environment); the test SIGKILLs the runner and polls until the child is
gone. No timing asserts: the waits are generous and only bound the test.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from processes import alive
from refbox_helpers import wait_until

from sim_ctrl import lifeline

WAIT = 30.0
"""Wall seconds any wait of a test may take."""


RUNNER = textwrap.dedent(
    """
    import os, subprocess, sys, time
    from sim_ctrl import lifeline
    child = subprocess.Popen(
        [sys.executable, "-c", sys.argv[1]],
        env={**os.environ, **(lifeline.child_environment() if sys.argv[2] == "env" else {})},
        start_new_session=True,
        preexec_fn=lifeline.parent_death_hook() if sys.argv[3] == "pdeathsig" else None,
    )
    print(child.pid, flush=True)
    time.sleep(120)
    """
)
SLEEPER = "import time; time.sleep(120)"
WATCHED = (
    "import os, subprocess, sys, time\n"
    "from sim_ctrl.lifeline import watch_runner\n"
    "assert watch_runner(poll_seconds=0.05) is not None\n"
    # a fork of the container, which the watchdog takes along (same process group)
    "fork = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(120)'])\n"
    "print(fork.pid, flush=True)\n"
    "time.sleep(120)\n"
)


def start_runner(child_code: str, env: bool, pdeathsig: bool) -> tuple[subprocess.Popen[str], int]:
    runner = subprocess.Popen(
        [
            sys.executable,
            "-c",
            RUNNER,
            child_code,
            "env" if env else "-",
            "pdeathsig" if pdeathsig else "-",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert runner.stdout is not None
    child = int(runner.stdout.readline())
    return runner, child


def kill(pid: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)


def test_the_parent_death_signal_ends_a_child_when_its_runner_is_killed() -> None:
    runner, child = start_runner(SLEEPER, env=False, pdeathsig=True)
    try:
        assert alive(child)
        runner.kill()
        runner.wait(timeout=WAIT)
        wait_until(lambda: not alive(child), WAIT, "the child to end with its runner")
    finally:
        kill(child)
        runner.kill()
        runner.communicate(timeout=WAIT)


def test_the_watchdog_ends_a_process_and_its_forks_when_the_runner_is_gone() -> None:
    runner, child = start_runner(WATCHED, env=True, pdeathsig=False)
    fork: int | None = None
    try:
        # The child prints its fork's pid on the stdout it shares with the runner.
        assert runner.stdout is not None
        fork = int(runner.stdout.readline())
        assert alive(child) and alive(fork)
        runner.kill()
        runner.wait(timeout=WAIT)
        wait_until(lambda: not alive(child), WAIT, "the watched process to exit")
        wait_until(lambda: not alive(fork), WAIT, "the watched process's fork to end")  # type: ignore[arg-type]
    finally:
        kill(child)
        if fork is not None:
            kill(fork)
        runner.kill()
        runner.communicate(timeout=WAIT)


def test_without_the_variable_nothing_is_watched() -> None:
    assert lifeline.watch_runner({}) is None


def test_a_runner_token_tells_a_live_runner_from_a_dead_one_and_a_reused_pid() -> None:
    assert lifeline.runner_alive(lifeline.runner_token())
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait(timeout=WAIT)
    assert not lifeline.runner_alive(f"{gone.pid}:1")
    pid, _, started = lifeline.runner_token().partition(":")
    if started:  # a later process with this runner's pid is another process
        assert not lifeline.runner_alive(f"{pid}:{int(started) + 1}")
    assert lifeline.runner_alive("not a token")  # never kill or remove on a misreading


def test_the_sweep_removes_only_the_work_folders_of_runners_that_are_gone(
    tmp_path: Path,
) -> None:
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait(timeout=WAIT)
    dead = tmp_path / "sim-ctrl-dead-x"
    live = tmp_path / "sim-ctrl-live-x"
    ownerless = tmp_path / "sim-ctrl-new-x"
    other = tmp_path / "not-ours"
    for folder in (dead, live, ownerless, other):
        folder.mkdir()
        (folder / "refbox.log").write_text("output")
    (dead / lifeline.OWNER_FILE).write_text(f"{gone.pid}:1\n")
    lifeline.mark_workdir(live)
    (other / lifeline.OWNER_FILE).write_text(f"{gone.pid}:1\n")

    removed = lifeline.sweep_workdirs(tmp_path, "sim-ctrl-")

    assert removed == [dead]
    assert not dead.exists()
    assert live.exists() and ownerless.exists() and other.exists()


@pytest.mark.parametrize("command", ["rcll-refbox", "run-game", "rcll-agent"])
def test_the_game_commands_exit_when_the_runner_named_in_their_environment_is_gone(
    command: str,
) -> None:
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait(timeout=WAIT)
    executable = Path(sys.executable).parent / command
    args = {
        "rcll-refbox": [
            "--team-cyan",
            "A",
            "--host",
            "127.0.0.1",
            "--port",
            "0",
            "--start-timeout",
            "100",
        ],
        "run-game": ["--port", "9", "--connect-timeout", "100"],
        "rcll-agent": ["idle", "--team", "A", "--color", "CYAN", "--port", "9"],
    }[command]
    env = {**os.environ, lifeline.RUNNER_ENV: f"{gone.pid}:1"}
    process = subprocess.run(
        [str(executable), *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=WAIT,
        start_new_session=True,
    )
    assert "the runner" in process.stderr and "is gone" in process.stderr, process.stderr
