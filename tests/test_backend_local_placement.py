"""CPU placement of a lockstep game's processes (`sim_ctrl.runner.placement`) on the
local backend: the policy as data, and real processes that report their own affinity.

A "probe" is a console script of this interpreter named `rcll-refbox` (so the policy
reads the game's time mode from it) whose first lines are those of rcll-agent (so the
fork server forks it); it prints the CPUs it, a thread of it, a forked child and an
exec'd child may run on. Each probe runs forked and exec'd. A whole tournament through
run-sim-jobs checks the real entry points and that placement changes no result. The
tests needing two CPUs skip on a runner allowed one. No timing asserts.
"""

from __future__ import annotations

import json
import os
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import pytest
from played import tournament_reports
from typer.testing import CliRunner

from sim_ctrl.cli.main import app
from sim_ctrl.config import CPU_PLACEMENT, ENV_CPU_PLACEMENT
from sim_ctrl.runner import placement
from sim_ctrl.runner.backends import forkserver
from sim_ctrl.runner.backends.base import GameContext
from sim_ctrl.runner.backends.local import LocalBackend, LocalHandle
from sim_ctrl.testing import templates_copy

WAIT = 30.0
"""Wall seconds any wait of a test may take."""
IMAGE = "sim-ctrl/rcll-sim:latest"
ALLOWED = sorted(os.sched_getaffinity(0))
two_cpus = pytest.mark.skipif(len(ALLOWED) < 2, reason="this runner may use one CPU only")
HEADER = f"#!{sys.executable}\nimport sys\nfrom sim_ctrl.cli.agent import main\n"
"""The first lines of the rcll-agent console script: what makes a script forkable."""
AFFINITY = textwrap.dedent(
    """
    import json, os, subprocess, threading
    seen = {"self": sorted(os.sched_getaffinity(0))}
    def in_thread():
        seen["thread"] = sorted(os.sched_getaffinity(0))
    thread = threading.Thread(target=in_thread)
    thread.start()
    thread.join()
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.write(write, json.dumps(sorted(os.sched_getaffinity(0))).encode())
        os._exit(0)
    os.close(write)
    os.waitpid(pid, 0)
    seen["forked"] = json.loads(os.read(read, 1000))
    seen["exec"] = json.loads(subprocess.run(
        [sys.executable, "-c", "import os; print(sorted(os.sched_getaffinity(0)))"],
        capture_output=True, text=True, check=True,
    ).stdout)
    print(json.dumps(seen), flush=True)
    """
)


def probe(folder: Path) -> str:
    path = folder / "rcll-refbox"
    if not path.exists():
        path.write_text(HEADER + AFFINITY)
        path.chmod(0o755)
    return str(path)


def game(namespace: str, refbox: str, *args: str, **env: str) -> list[dict[str, Any]]:
    """One pod: a refbox probe and a second probe container (an agent's stand-in)."""
    return [
        {
            "apiVersion": "v1",
            "kind": "Pod",
            "metadata": {"name": "sim", "namespace": namespace},
            "spec": {
                "restartPolicy": "Never",
                "containers": [
                    {
                        "name": name,
                        "image": IMAGE,
                        "command": [refbox],
                        "args": list(args) if name == "refbox" else [],
                        "env": [{"name": k, "value": v} for k, v in env.items()]
                        if name == "refbox"
                        else [],
                    }
                    for name in ("refbox", "agent")
                ],
            },
        }
    ]


def context(number: int) -> GameContext:
    return GameContext(job_name=f"T:00000{number}:A-vs-B", namespace=f"sim-t-pin-{number}")


@pytest.fixture
def handles() -> Iterator[list[tuple[LocalBackend, LocalHandle]]]:
    """Games to tear down after the test."""
    made: list[tuple[LocalBackend, LocalHandle]] = []
    yield made
    for backend, handle in made:
        backend.teardown(handle)


def play(
    backend: LocalBackend,
    objects: list[dict[str, Any]],
    number: int,
    handles: list[tuple[LocalBackend, LocalHandle]],
) -> tuple[LocalHandle, list[dict[str, list[int]]]]:
    """Launch, wait, and read what each probe saw (the game stays placed until teardown)."""
    handle = backend.launch(objects, context(number))
    handles.append((backend, handle))
    outcome = backend.wait(handle, [], timeout=WAIT)
    assert outcome.finished and {c.exit_code for c in outcome.containers} == {0}
    seen = [
        json.loads(backend.logs(handle, p.pod, p.container).splitlines()[-1])
        for p in handle.processes
    ]
    return handle, seen


# ---- the policy ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("argv", "env", "mode"),
    [
        (["/venv/bin/rcll-refbox"], {}, "lockstep"),
        (["rcll-refbox", "--time-mode", "realtime"], {}, "realtime"),
        (
            ["rcll-refbox", "--time-mode=realtime"],
            {"RCLL_REFBOX_TIME_MODE": "lockstep"},
            "realtime",
        ),
        (["rcll-refbox"], {"RCLL_REFBOX_TIME_MODE": "realtime"}, "realtime"),
        (["rcll-refbox", "--config", "/etc/refbox.yaml"], {}, None),
        (["run-game", "--time-mode", "lockstep"], {}, None),
    ],
)
def test_the_time_mode_is_read_as_the_refbox_reads_it(
    argv: list[str], env: dict[str, str], mode: str | None
) -> None:
    others = [(["run-game"], {"RCLL_REFBOX_TIME_MODE": "realtime"})]
    assert placement.game_time_mode([*others, (argv, env)]) == mode


def test_games_go_to_the_least_used_cpu_and_share_when_there_are_more() -> None:
    placer = placement.Placer([3, 5])
    first, second, third = placer.place(), placer.place(), placer.place()
    assert first is not None and second is not None and third is not None
    assert {first.cpu_list, second.cpu_list} == {"3", "5"}
    assert placer.games() == ({3: 2, 5: 1} if third.cpu_list == "3" else {3: 1, 5: 2})
    placer.release(first)
    placer.release(third)
    fourth = placer.place()
    assert fourth is not None and fourth.cpus != second.cpus  # the least-used one
    assert placement.Placer([2]).place() is None  # one CPU: nothing to choose


def test_only_lockstep_games_are_placed_and_off_places_nothing() -> None:
    placer = placement.Placer([0, 1])
    lockstep = [(["rcll-refbox"], {})]
    realtime = [(["rcll-refbox"], {"RCLL_REFBOX_TIME_MODE": "realtime"})]
    assert placement.place_game("auto", lockstep, placer) is not None
    assert placement.place_game("auto", realtime, placer) is None
    assert placement.place_game("off", lockstep, placer) is None
    assert sorted(placer.games().values()) == [0, 1]  # the lockstep game only


def test_the_mode_comes_from_the_option_the_variable_or_the_default() -> None:
    assert placement.placement_mode(environ={}) == CPU_PLACEMENT == "auto"
    assert placement.placement_mode(environ={ENV_CPU_PLACEMENT: " OFF "}) == "off"
    assert placement.placement_mode("auto", environ={ENV_CPU_PLACEMENT: "off"}) == "auto"
    with pytest.raises(ValueError, match="not one of auto, off"):
        placement.placement_mode("pinned")


def test_run_sim_jobs_refuses_an_unknown_placement_in_one_line(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app,
        ["run-sim-jobs", "--db", f"sqlite:///{tmp_path / 'none.sqlite'}", "--cpu-placement", "x"],
    )
    assert result.exit_code == 2
    assert "--cpu-placement" in result.output and "auto, off" in result.output


# ---- real processes ------------------------------------------------------------------------
@two_cpus
@pytest.mark.parametrize("forks", [True, False], ids=["forked", "exec"])
def test_every_process_of_a_lockstep_game_and_its_children_run_on_its_cpu(
    tmp_path: Path, forks: bool, handles: list[tuple[LocalBackend, LocalHandle]]
) -> None:
    backend = LocalBackend(teardown_timeout=2.0, fork_server=forks, placer=placement.Placer())
    handle, seen = play(backend, game(context(1).namespace, probe(tmp_path)), 1, handles)
    assert [isinstance(p.popen, forkserver.ForkedChild) for p in handle.processes] == [forks] * 2
    assert handle.placement is not None and len(handle.placement.cpus) == 1
    cpu = sorted(handle.placement.cpus)
    for report in seen:
        assert report == {"self": cpu, "thread": cpu, "forked": cpu, "exec": cpu}


@two_cpus
def test_two_games_at_once_get_different_cpus(
    tmp_path: Path, handles: list[tuple[LocalBackend, LocalHandle]]
) -> None:
    shared = placement.Placer(ALLOWED[:2])
    backends = [LocalBackend(teardown_timeout=2.0, placer=shared) for _ in range(2)]
    runs = [
        play(b, game(context(n).namespace, probe(tmp_path)), n, handles)
        for n, b in enumerate(backends, 1)
    ]
    cpus = [sorted(handle.placement.cpus) for handle, _ in runs if handle.placement]
    assert sorted(cpus) == [[ALLOWED[0]], [ALLOWED[1]]]
    for (_, seen), cpu in zip(runs, cpus, strict=True):
        assert {json.dumps(r["self"]) for r in seen} == {json.dumps(cpu)}
    for backend, handle in handles:
        backend.teardown(handle)
    assert shared.games() == {ALLOWED[0]: 0, ALLOWED[1]: 0}  # teardown gave them back


@pytest.mark.parametrize(
    ("mode", "env"),
    [("off", {}), ("auto", {"RCLL_REFBOX_TIME_MODE": "realtime"})],
    ids=["off", "realtime"],
)
def test_off_and_realtime_games_leave_the_affinity_alone(
    tmp_path: Path,
    mode: str,
    env: dict[str, str],
    handles: list[tuple[LocalBackend, LocalHandle]],
) -> None:
    backend = LocalBackend(teardown_timeout=2.0, cpu_placement=mode, placer=placement.Placer())
    handle, seen = play(backend, game(context(1).namespace, probe(tmp_path), **env), 1, handles)
    assert handle.placement is None
    for report in seen:
        assert set(map(json.dumps, report.values())) == {json.dumps(ALLOWED)}


@two_cpus
def test_a_launch_that_fails_gives_its_cpu_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    shared = placement.Placer(ALLOWED[:2])
    backend = LocalBackend(teardown_timeout=2.0, placer=shared)
    start = backend._start
    placed_while_starting: list[int] = []

    def start_then_fail(handle: LocalHandle, plan: Any) -> Any:
        placed_while_starting.append(sum(shared.games().values()))
        if len(placed_while_starting) == 2:
            raise OSError("the agent's container could not be started")
        return start(handle, plan)

    monkeypatch.setattr(backend, "_start", start_then_fail)
    with pytest.raises(OSError, match="could not be started"):
        backend.launch(game(context(3).namespace, probe(tmp_path)), context(3))
    assert placed_while_starting == [1, 1]  # the game held a CPU while it started
    assert shared.games() == {ALLOWED[0]: 0, ALLOWED[1]: 0}  # and gave it back


# ---- a whole tournament: the real entry points, and the same results ----------------------
class RecordingBackend(LocalBackend):
    """Records the affinity of each started process right after launch (they all live
    then: the refbox waits for the agents, run-game and the agents for the game)."""

    seen: ClassVar[list[tuple[str, list[int] | None, list[list[int]]]]] = []

    def launch(self, objects: Any, context: GameContext) -> LocalHandle:
        handle = super().launch(objects, context)
        affinities = [sorted(os.sched_getaffinity(p.popen.pid)) for p in handle.processes]
        placed = sorted(handle.placement.cpus) if handle.placement else None
        self.seen.append((context.namespace, placed, affinities))
        return handle


def reports(tmp_path: Path, templates: Path, mode: str) -> dict[str, Any]:
    return tournament_reports(
        tmp_path / f"jobs-{mode}.sqlite",
        templates,
        "P",
        ("greedy", "idle"),
        17,
        lambda: RecordingBackend(teardown_timeout=5.0, cpu_placement=mode),
    )


def test_a_tournament_runs_placed_with_the_same_reports_as_unplaced(tmp_path: Path) -> None:
    templates = templates_copy(tmp_path, ["--rule", "production_time=300"])
    RecordingBackend.seen = []
    placed = reports(tmp_path, templates, "auto")
    placed_seen, RecordingBackend.seen = RecordingBackend.seen, []
    unplaced = reports(tmp_path, templates, "off")
    assert sorted(placed) == sorted(unplaced) and len(placed) == 2
    for name, report in placed.items():
        assert report == unplaced[name], name
    assert len(placed_seen) == 2 and all(len(found) == 4 for _, _, found in placed_seen)
    for _, cpus, found in placed_seen:  # refbox, run-game and both agents on the game's CPU
        assert found == [cpus or ALLOWED] * 4
    for _, cpus, found in RecordingBackend.seen:
        assert cpus is None and found == [ALLOWED] * 4
