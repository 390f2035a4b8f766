"""The local backend's fork server: sim_ctrl's own commands are forked, and a forked
process looks from the outside exactly as an exec'd one.

Real processes throughout: a "probe" is a console script of this interpreter
whose first lines are those of rcll-agent's (so the fork server takes it)
followed by code that reports what the process sees. Each probe runs once
forked and once exec'd (`LocalBackend(fork_server=False)`), and the two
reports must agree. Real entry points (rcll-agent, whole games through
run-sim-jobs) are forked too, and give the same logs and reports as exec'd.
No timing asserts: waits only bound the tests.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from played import tournament_reports
from processes import alive
from refbox_helpers import wait_until

from sim_ctrl.lifeline import RUNNER_ENV
from sim_ctrl.runner.backends import forkserver
from sim_ctrl.runner.backends.base import GameContext
from sim_ctrl.runner.backends.local import NAMESPACE_ENV, LocalBackend, LocalHandle
from sim_ctrl.testing import templates_copy

WAIT = 30.0
"""Wall seconds any wait of a test may take."""
IMAGE = "sim-ctrl/agent:latest"
CONTEXT = GameContext(job_name="T:000001:A-vs-B", namespace="sim-t-000001-fork-1")
HEADER = f"#!{sys.executable}\nimport sys\nfrom sim_ctrl.cli.agent import main\n"
"""The first lines of the rcll-agent console script: what makes a script forkable."""

REPORT = textwrap.dedent(
    """
    import json, logging, os, random, signal
    def proc(name):
        return open(f"/proc/self/{name}", "rb").read().decode()
    print(json.dumps({
        "argv": sys.argv,
        "orig_argv": sys.orig_argv,
        "cwd": os.getcwd(),
        "env": dict(os.environ),
        "proc_environ": sorted(v for v in proc("environ").split("\\0") if v),
        "proc_cmdline": proc("cmdline").rstrip("\\0").split("\\0"),
        "comm": proc("comm").strip(),
        "fds": sorted(os.listdir("/proc/self/fd")),
        "fd_targets": [os.readlink(f"/proc/self/fd/{fd}") for fd in (0, 1, 2)],
        "own_session": os.getsid(0) == os.getpid() == os.getpgrp(),
        "path0": sys.path[0],
        "main": [__name__, __file__],
        "signals": {int(s): str(signal.getsignal(s)) for s in signal.valid_signals()},
        "blocked": sorted(int(s) for s in signal.pthread_sigmask(signal.SIG_BLOCK, [])),
        "stdio": [
            [s.name if hasattr(s, "name") else None, s.encoding, s.errors, s.line_buffering]
            for s in (sys.stdin, sys.stdout, sys.stderr)
        ],
        "log_handlers": len(logging.getLogger().handlers),
        "random": random.random(),
        "stdin": sys.stdin.read(),
    }), flush=True)
    print("to stderr", file=sys.stderr, flush=True)
    sys.exit(int(os.environ.get("EXIT", "0")))
    """
)


def probe(folder: Path, name: str, body: str, header: str = HEADER) -> str:
    path = folder / name
    path.write_text(header + body)
    path.chmod(0o755)
    return str(path)


def pod(name: str, command: list[str], *args: str, **env: str) -> dict[str, Any]:
    return {
        "apiVersion": "v1",
        "kind": "Pod",
        "metadata": {"name": name, "namespace": CONTEXT.namespace},
        "spec": {
            "restartPolicy": "Never",
            "containers": [
                {
                    "name": "main",
                    "image": IMAGE,
                    "command": command,
                    "args": list(args),
                    "env": [{"name": k, "value": v} for k, v in env.items()],
                }
            ],
        },
    }


@pytest.fixture
def backends() -> Iterator[dict[bool, LocalBackend]]:
    """A forking and an exec'ing backend whose games are torn down after the test."""
    made = {forks: LocalBackend(teardown_timeout=2.0, fork_server=forks) for forks in (True, False)}
    handles: list[tuple[LocalBackend, LocalHandle]] = []
    for backend in made.values():
        launch = backend.launch

        def tracked(objects: Any, context: Any, _b: Any = backend, _l: Any = launch) -> Any:
            handle = _l(objects, context)
            handles.append((_b, handle))
            return handle

        backend.launch = tracked  # type: ignore[method-assign]
    yield made
    for backend, handle in handles:
        backend.teardown(handle)


def run_pod(backend: LocalBackend, objects: list[dict[str, Any]]) -> tuple[LocalHandle, Any]:
    handle = backend.launch(objects, CONTEXT)
    outcome = backend.wait(handle, [], timeout=WAIT)
    assert outcome.finished
    return handle, outcome


def forked(handle: LocalHandle) -> list[bool]:
    return [isinstance(p.popen, forkserver.ForkedChild) for p in handle.processes]


# ---- a forked process is an exec'd one, seen from outside ------------------------------
def test_a_forked_probe_sees_what_an_exec_d_one_sees(
    tmp_path: Path, backends: dict[bool, LocalBackend]
) -> None:
    command = probe(tmp_path, "probe", REPORT)
    seen = {}
    for forks, backend in backends.items():
        game = [pod("p", [command], "--flag", "value with spaces", EXIT="3", FOO="bar")]
        handle, outcome = run_pod(backend, game)
        assert forked(handle) == [forks]
        (container,) = outcome.containers
        assert (container.exit_code, container.reason) == (3, "Error")
        report, err = backend.logs(handle, "p", "main").splitlines()
        assert err == "to stderr"
        seen[forks] = json.loads(report)
        seen[forks]["workdir"] = str(handle.workdir)
    fork, exec_d = seen[True], seen[False]
    assert fork.pop("random") != exec_d.pop("random")
    for report in (fork, exec_d):
        workdir = report.pop("workdir")
        assert report.pop("cwd") == workdir
        log = report["fd_targets"].pop(1)
        assert log == report["fd_targets"].pop(1) == f"{workdir}/p/main.log"
    assert fork.keys() == exec_d.keys()
    for key in fork:
        assert fork[key] == exec_d[key], key
    assert fork["argv"] == [command, "--flag", "value with spaces"]
    assert fork["proc_cmdline"] == [sys.executable, *fork["argv"]]
    assert fork["env"]["FOO"] == "bar" and fork["env"][NAMESPACE_ENV] == CONTEXT.namespace
    assert fork["proc_environ"] == sorted(f"{k}={v}" for k, v in fork["env"].items())
    assert fork["comm"] == "probe" and fork["own_session"]
    assert fork["fds"] == ["0", "1", "2", "3"]  # 3: the listing's own descriptor
    assert fork["fd_targets"] == ["/dev/null"]
    assert fork["main"] == ["__main__", command] and fork["log_handlers"] == 0
    assert fork["stdin"] == ""


ENDINGS = {
    "threads and atexit": (
        "import atexit, threading, time\n"
        "atexit.register(print, 'atexit ran')\n"
        "threading.Thread(target=lambda: (time.sleep(0.2), print('thread done'))).start()\n"
        "print('main done', end='')  # buffered, no newline: flushed at exit\n"
    ),
    "exit with a message": "print('out')\nsys.exit('bye')\n",
    "exit 300": "sys.exit(300)\n",
    "an exception": "def f():\n    raise ValueError('boom')\nf()\n",
    "an interrupt": "raise KeyboardInterrupt\n",
}


@pytest.mark.parametrize("ending", ENDINGS)
def test_a_forked_process_ends_as_an_exec_d_one(
    tmp_path: Path, backends: dict[bool, LocalBackend], ending: str
) -> None:
    command = probe(tmp_path, "ending", ENDINGS[ending])
    results = {}
    for forks, backend in backends.items():
        handle, outcome = run_pod(backend, [pod("p", [command])])
        assert forked(handle) == [forks]
        container = outcome.containers[0]
        results[forks] = (container.exit_code, container.reason, backend.logs(handle, "p", "main"))
    assert results[True] == results[False]
    assert results[True][0] == {"exit 300": 44, "an interrupt": 130}.get(
        ending, 0 if ending.startswith("threads") else 1
    )


def test_forked_children_draw_their_own_random_numbers(
    tmp_path: Path, backends: dict[bool, LocalBackend]
) -> None:
    command = probe(tmp_path, "draw", "import random\nprint(random.random())\n")
    handle, _ = run_pod(backends[True], [pod("a", [command]), pod("b", [command])])
    assert forked(handle) == [True, True]
    draws = {backends[True].logs(handle, name, "main") for name in ("a", "b")}
    assert len(draws) == 2


def test_an_entry_point_is_forked_with_the_same_output_and_exit_code(
    backends: dict[bool, LocalBackend],
) -> None:
    agent = ["rcll-agent"]
    args = ["idle", "--team-cyan", "A", "--key", "k", "--port", "1", "--connect-timeout", "0.2"]
    results = {}
    for forks, backend in backends.items():
        handle, outcome = run_pod(backend, [pod("agent", agent, *args)])
        assert forked(handle) == [forks]
        results[forks] = (outcome.containers[0].exit_code, backend.logs(handle, "agent", "main"))
    assert results[True] == results[False]
    code, text = results[True]
    assert code == 1 and "cannot reach the refbox" in text


# ---- what is not forked ----------------------------------------------------------------
def test_other_commands_are_exec_d(tmp_path: Path, backends: dict[bool, LocalBackend]) -> None:
    other_module = probe(tmp_path, "other", "print('hi')\n", header=f"#!{sys.executable}\n")
    other_python = probe(tmp_path, "py", "print('hi')\n", header=HEADER.replace("#!", "#!/x"))
    game = [
        pod("python", ["python", "-c", "print('hi')"]),
        pod("module", [other_module]),
        pod("shell", ["/bin/sh", "-c", "exec " + probe(tmp_path, "via-sh", "print('hi')\n")]),
        pod("seed", [probe(tmp_path, "seed", "print('hi')\n")], PYTHONHASHSEED="5"),
    ]
    handle, outcome = run_pod(backends[True], game)
    assert forked(handle) == [False, False, False, False]
    assert [c.exit_code for c in outcome.containers] == [0, 0, 0, 0]
    assert not forkserver.forkable([other_python])
    assert forkserver.forkable([probe(tmp_path, "yes", "pass\n")])


def test_the_opt_out_variable_turns_forking_off(monkeypatch: pytest.MonkeyPatch) -> None:
    for value, enabled in (("0", False), ("off", False), ("no", False), ("1", True), ("", True)):
        monkeypatch.setenv("SIM_CTRL_FORK_SERVER", value)
        assert forkserver.fork_server_enabled() is enabled
        assert LocalBackend().fork_server is enabled
    assert LocalBackend(fork_server=True).fork_server


def test_a_fork_server_that_cannot_start_is_said_once_and_processes_are_exec_d(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    forkserver.close_shared()
    monkeypatch.setattr(forkserver, "BOOTSTRAP", "import sys; sys.exit(3)  # {bin} {fd}")
    command = probe(tmp_path, "probe", "print('hi')\n")
    backend = LocalBackend(teardown_timeout=2.0, fork_server=True)
    try:
        with caplog.at_level(logging.WARNING, logger=forkserver.__name__):
            for _ in range(2):
                handle, outcome = run_pod(backend, [pod("p", [command])])
                backend.teardown(handle)
                assert forked(handle) == [False] and outcome.containers[0].exit_code == 0
        warnings = [r.getMessage() for r in caplog.records]
        assert len(warnings) == 1 and "could not start" in warnings[0], warnings
    finally:
        forkserver.close_shared()


# ---- teardown and dying --------------------------------------------------------------
STUBBORN = textwrap.dedent(
    """
    import signal, subprocess, time
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    print(child.pid, flush=True)
    time.sleep(60)
    """
)


def test_teardown_kills_a_forked_process_group_that_ignores_sigterm(tmp_path: Path) -> None:
    backend = LocalBackend(teardown_timeout=0.5, fork_server=True)
    handle = backend.launch([pod("p", [probe(tmp_path, "stubborn", STUBBORN)])], CONTEXT)
    try:
        assert forked(handle) == [True]
        wait_until(lambda: backend.logs(handle, "p", "main").strip(), WAIT, "the grandchild's pid")
        grandchild = int(backend.logs(handle, "p", "main").split()[0])
        leader = handle.processes[0].popen.pid
        assert alive(leader) and alive(grandchild)
        assert backend.wait(handle, [], timeout=0.2).containers[0].state == "running"
    finally:
        backend.teardown(handle)
    wait_until(lambda: not alive(leader) and not alive(grandchild), WAIT, "the forked group to end")
    assert handle.processes[0].popen.returncode == -signal.SIGKILL
    assert not handle.workdir.exists()


RUNNER = textwrap.dedent(
    """
    import json, sys, time
    from sim_ctrl.runner.backends import forkserver
    from sim_ctrl.runner.backends.base import GameContext
    from sim_ctrl.runner.backends.local import LocalBackend
    pod = json.loads(sys.argv[1])
    backend = LocalBackend(fork_server=True)
    handle = backend.launch([pod], GameContext("T:1:a", "sim-t-1-fork-kill"))
    pids = [p.popen.pid for p in handle.processes]
    print(json.dumps({"server": forkserver.shared({}).pid, "children": pids}), flush=True)
    time.sleep(120)
    """
)


def test_a_killed_runner_leaves_no_forked_process_and_no_fork_server(tmp_path: Path) -> None:
    sleeper = probe(tmp_path, "sleeper", STUBBORN)
    runner = subprocess.Popen(
        [sys.executable, "-c", RUNNER, json.dumps(pod("p", [sleeper]))],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert runner.stdout is not None
        started = json.loads(runner.stdout.readline())
        server, (child,) = started["server"], started["children"]
        wait_until(lambda: alive(child), WAIT, "the child")
        status = Path(f"/proc/{child}/status").read_text()
        assert f"PPid:\t{server}\n" in status  # forked by the fork server
        environ = Path(f"/proc/{child}/environ").read_bytes().split(b"\0")
        assert f"{RUNNER_ENV}={runner.pid}:".encode() in b"\0".join(environ)
        runner.kill()
        runner.wait(timeout=WAIT)
        wait_until(lambda: not alive(server) and not alive(child), WAIT, "the game and fork server")
    finally:
        runner.kill()
        runner.wait(timeout=WAIT)
        if runner.stdout is not None:
            runner.stdout.close()


def test_a_killed_fork_server_ends_its_children_and_a_new_one_takes_over(
    tmp_path: Path, backends: dict[bool, LocalBackend]
) -> None:
    backend = backends[True]
    handle = backend.launch(
        [pod("p", [probe(tmp_path, "s", "import time; time.sleep(60)")])], CONTEXT
    )
    assert forked(handle) == [True]
    server = forkserver.shared({})
    assert server is not None
    os.kill(server.pid, signal.SIGKILL)
    outcome = backend.wait(handle, [], timeout=WAIT)
    assert outcome.finished and outcome.containers[0].exit_code == 137
    again, outcome = run_pod(backend, [pod("q", [probe(tmp_path, "t", "print('again')\n")])])
    assert forked(again) == [True] and backend.logs(again, "q", "main") == "again\n"
    assert forkserver.shared({}) is not server


# ---- determinism ---------------------------------------------------------------------------
def reports(tmp_path: Path, templates: Path, forks: bool) -> dict[str, Any]:
    db = tmp_path / f"jobs-{forks}.sqlite"
    return tournament_reports(
        db, templates, "D", ("greedy", "pddl"), 21, lambda: LocalBackend(fork_server=forks)
    )


def test_the_same_seeds_give_the_same_reports_forked_and_exec_d(tmp_path: Path) -> None:
    templates = templates_copy(tmp_path, ["--rule", "production_time=300"])
    forked_reports = reports(tmp_path, templates, True)
    exec_reports = reports(tmp_path, templates, False)
    assert sorted(forked_reports) == sorted(exec_reports) and len(forked_reports) == 2
    for name, report in forked_reports.items():
        assert report == exec_reports[name], name
