"""The refbox and agents as separate processes over real TCP, through the
console scripts `rcll-refbox` and `rcll-agent`: a whole game, and the exit
codes a tournament script relies on (0 played, 1 unreachable or port taken,
2 bad settings, 3 hello refused).

The scripts are found next to the running interpreter, so the tests work in
any virtual environment the package is installed in. Every process is
bounded by a timeout and killed if a test fails.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

from refbox_helpers import CONTROLLER, CYAN, HOST, free_port, running_refbox

from sim_ctrl.agents import AGENTS
from sim_ctrl.sim.report import validate_report

BIN = Path(sys.executable).parent
REFBOX = BIN / "rcll-refbox"
AGENT = BIN / "rcll-agent"
GAME_TIMEOUT = 30.0
"""Wall seconds a whole game of processes may take (it takes a few)."""
QUICK_TIMEOUT = 15.0
"""Wall seconds for a process that should exit at once."""


def run(args: list[str | Path], timeout: float = QUICK_TIMEOUT) -> subprocess.CompletedProcess[str]:
    """Run a console script to completion (killed after `timeout`)."""
    return subprocess.run(
        [str(a) for a in args], capture_output=True, text=True, timeout=timeout, check=False
    )


@contextlib.contextmanager
def started(
    *commands: list[str | Path], env: dict[str, str] | None = None
) -> Iterator[list[subprocess.Popen[str]]]:
    """Start the commands (in `env`, if given); kill whichever still runs when the block ends."""
    processes: list[subprocess.Popen[str]] = []
    try:
        for command in commands:
            processes.append(
                subprocess.Popen(
                    [str(a) for a in command],
                    stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE,
                    text=True,
                    env=env,
                )
            )
        yield processes
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()
            process.communicate(timeout=QUICK_TIMEOUT)


def magenta_agent_name() -> str:
    """The issue asks for greedy vs pddl; until the pddl agent lands, greedy vs greedy."""
    return "pddl" if "pddl" in AGENTS else "greedy"


def test_a_whole_game_between_a_refbox_and_two_agent_processes(tmp_path: Path) -> None:
    port = str(free_port())
    report_file = tmp_path / "report.json"
    refbox = [REFBOX, "--team-cyan", "A", "--key-cyan", "ka", "--team-magenta", "B"]
    refbox += ["--key-magenta", "kb", "--seed", "3", "--port", port, "--report", report_file]
    # A generous step timeout: on a loaded machine an agent process may be descheduled
    # for longer than the default 2 s, and no step may be skipped below.
    refbox += ["--start-timeout", "20", "--step-timeout", "10"]
    magenta = magenta_agent_name()
    agent = ["--port", port, "--connect-timeout", "20"]
    with started(
        refbox,
        [AGENT, "greedy", "--team", "A", "--color", "CYAN", "--key", "ka", *agent],
        [AGENT, magenta, "--team", "B", "--color", "MAGENTA", "--key", "kb", *agent],
    ) as (box, cyan, other):
        box_out, box_err = box.communicate(timeout=GAME_TIMEOUT)
        cyan_out, cyan_err = cyan.communicate(timeout=QUICK_TIMEOUT)
        other_out, other_err = other.communicate(timeout=QUICK_TIMEOUT)
    assert box.returncode == 0, box_err
    assert cyan.returncode == 0, cyan_err
    assert other.returncode == 0, other_err
    assert "game over" in cyan_out and "game over" in other_out
    last_line = box_out.strip().splitlines()[-1]
    report = json.loads(report_file.read_text(encoding="utf-8"))
    assert report == json.loads(last_line)
    validate_report(report)
    assert report["seed"] == 3
    assert report["teams"] == ["A", "B"]
    assert report["start-time"] and report["end-time"]
    for team, name in (("CYAN", "A"), ("MAGENTA", "B")):
        record = report["agents"][team]
        assert (record["agent"], record["status"]) == (name, "OK"), record
        assert record["skipped_steps"] == 0
    assert report["total-points"][0] > 0, "the greedy agent (cyan) scored nothing"


def test_an_agent_with_a_wrong_key_exits_3_and_says_why() -> None:
    # Manual start: the refbox waits however long the agent process takes to start.
    with running_refbox(start="manual", rules={"production_time": 30.0}) as box:
        identity = ["--team", "A", "--color", "CYAN", "--key", "wrong"]
        result = run(
            [AGENT, "greedy", *identity, "--port", str(box.port), "--connect-timeout", "5"]
        )
        controller = box.client()
        controller.hello(**CONTROLLER)
        controller.result("start_game")
        box.join()
    assert result.returncode == 3, result.stderr
    assert "refused" in result.stderr
    assert "wrong crypto key for A" in result.stderr


def test_an_agent_with_no_refbox_listening_exits_1() -> None:
    port = free_port()
    identity = ["--team", CYAN["team"], "--color", "CYAN", "--key", CYAN["key"]]
    result = run([AGENT, "greedy", *identity, "--port", str(port), "--connect-timeout", "0.5"])
    assert result.returncode == 1, result.stderr
    assert f"cannot reach the refbox at 127.0.0.1:{port}" in result.stderr


def test_the_refbox_refuses_a_bad_time_mode_with_exit_2() -> None:
    result = run([REFBOX, "--team-cyan", "A", "--time-mode", "warp", "--port", str(free_port())])
    assert result.returncode == 2, result.stderr
    assert "time_mode must be lockstep or realtime" in result.stderr
    assert result.stdout == ""


def test_the_refbox_on_a_port_in_use_exits_1() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind((HOST, 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = run([REFBOX, "--team-cyan", "A", "--port", str(port), "--start-timeout", "1"])
    assert result.returncode == 1, result.stderr
    assert f"cannot listen on 127.0.0.1:{port}" in result.stderr
    assert result.stdout == ""


def test_a_pddl_agent_process_plays_the_same_game_whatever_its_hash_seed(tmp_path: Path) -> None:
    # pyperplan's own FF heuristic breaks ties in string hash order (with it this
    # game's plans differ between hash seeds 0 and 2, see test_pddl_determinism.py);
    # the agent's OrderedFF does not, and rcll-agent no longer pins the hash seed.
    reports = []
    for hash_seed in ("0", "2"):
        port = str(free_port())
        refbox = [REFBOX, "--team-cyan", "A", "--key-cyan", "ka", "--team-magenta", "B"]
        refbox += ["--key-magenta", "kb", "--seed", "0", "--port", port]
        refbox += ["--start-timeout", "20", "--step-timeout", "10"]
        agent = ["--port", port, "--connect-timeout", "20"]
        env = {**os.environ, "PYTHONHASHSEED": hash_seed}
        with started(
            refbox,
            [AGENT, "greedy", "--team", "A", "--color", "CYAN", "--key", "ka", *agent],
            [AGENT, "pddl", "--team", "B", "--color", "MAGENTA", "--key", "kb", *agent],
            env=env,
        ) as (box, _cyan, magenta):
            box_out, box_err = box.communicate(timeout=GAME_TIMEOUT)
            _, magenta_err = magenta.communicate(timeout=QUICK_TIMEOUT)
        assert box.returncode == 0, box_err
        assert magenta.returncode == 0, magenta_err
        report = json.loads(box_out.strip().splitlines()[-1])
        for key in ("start-time", "end-time"):
            report.pop(key)
        for record in report["agents"].values():
            record.pop("wait_budget", None)  # wall time spent waiting for the agent
        reports.append(report)
    assert reports[0]["total-points"][1] > 0
    assert reports[0] == reports[1]
