"""Helpers shared by sim_ctrl's own tests and benchmarks; no command uses them,
and they are no API (no promise they stay).

They stay in the package on purpose: a benchmark runs as a plain script
(`.venv/bin/python benchmarks/bench_reclaim.py`), which finds the installed
package but not tests/, so a helper both need lives here rather than in a copy
per side or behind a sys.path edit in the benchmark. The cost is ~70 lines in
the wheel, importing only sim_ctrl.config, .lifeline and the local backend.
Only what a benchmark needs too belongs here; helpers of the tests alone stay
in tests/ (refbox_helpers.py, processes.py, scripted.py). They are:

- `CHROMIUM_ARGS`, how the viewer's browser tests and benchmarks/bench_viewer.py
  start headless Chromium;
- `templates_copy` copies the shipped job templates with arguments added to
  the refbox command (a shorter game, realtime, a bad flag) and, if asked,
  more greedy teams;
- `runner_game_processes` lists the processes a run-sim-jobs runner started
  for its games on the local backend, by the runner (`SIM_CTRL_RUNNER`,
  sim_ctrl.lifeline) and the game's namespace (`SIM_CTRL_NAMESPACE`) in their
  environment: other runs on the machine play games of the same names.

Used by tests/test_run_sim_jobs.py, test_local_fork.py, test_docker_tournament.py,
test_runner_store.py, test_teams.py, test_viewer_browser.py, tests/fake_kube,
benchmarks/bench_reclaim.py and bench_viewer.py.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from sim_ctrl.config import default_templates_dir
from sim_ctrl.lifeline import RUNNER_ENV
from sim_ctrl.runner.backends.local import NAMESPACE_ENV

CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
"""Headless Chromium's flags: as root in a container, no GPU, nothing fetched."""
REFBOX_COMMAND = 'command: ["rcll-refbox"]'
"""The refbox command of the shipped sim template (a copy extends it)."""


def templates_copy(
    folder: Path, refbox_args: list[str], extra_teams: int = 0, *, name: str = "templates"
) -> Path:
    """`folder / name`: the shipped templates with `refbox_args` added to the refbox
    command, and `extra_teams` more greedy teams (greedy2, greedy3, ...)."""
    copy = folder / name
    shutil.copytree(default_templates_dir(), copy)
    sim = copy / "sim-refbox.yaml.j2"
    text = sim.read_text()
    if REFBOX_COMMAND not in text:
        raise AssertionError(f"{sim} no longer has {REFBOX_COMMAND!r}")
    quoted = ", ".join(f'"{arg}"' for arg in ["rcll-refbox", *refbox_args])
    sim.write_text(text.replace(REFBOX_COMMAND, f"command: [{quoted}]"))
    for number in range(2, 2 + extra_teams):
        shutil.copy(copy / "team-greedy.j2", copy / f"team-greedy{number}.j2")
    return copy


def runner_game_processes(*runners: int, namespace_prefix: str = "") -> list[int]:
    """Pids of the processes that the runners with these pids started for games whose
    namespace starts with `namespace_prefix` (any game when it is empty)."""
    owners = tuple(f"{RUNNER_ENV}={runner}:".encode() for runner in runners)
    namespace = f"{NAMESPACE_ENV}={namespace_prefix}".encode()
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            environ = (entry / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if any(var.startswith(namespace) for var in environ) and any(
            var.startswith(owners) for var in environ
        ):
            pids.append(int(entry.name))
    return pids
