"""The shipped templates copied for a test, with arguments added to the refbox command.

Shared by the run-sim-jobs tests of every backend (tests/test_run_sim_jobs.py,
tests/test_docker_tournament.py, and through `fake_kube.short_templates` the
Kubernetes ones): games are shortened or changed by giving the refbox a
`--rule`, `--time-mode`, ... in a copy of the templates.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from sim_ctrl.config import default_templates_dir

REFBOX_COMMAND = 'command: ["rcll-refbox"]'
"""The refbox command of the shipped sim template (the copy extends it)."""


def templates_copy(
    tmp_path: Path, refbox_args: list[str], extra_teams: int = 0, *, name: str = "templates"
) -> Path:
    """`tmp_path / name`: the shipped templates with `refbox_args` added to the refbox
    command, and `extra_teams` more greedy teams (greedy2, greedy3, ...)."""
    folder = tmp_path / name
    shutil.copytree(default_templates_dir(), folder)
    sim = folder / "sim-refbox.yaml.j2"
    text = sim.read_text()
    assert REFBOX_COMMAND in text
    quoted = ", ".join(f'"{arg}"' for arg in ["rcll-refbox", *refbox_args])
    sim.write_text(text.replace(REFBOX_COMMAND, f"command: [{quoted}]"))
    for number in range(2, 2 + extra_teams):
        shutil.copy(folder / "team-greedy.j2", folder / f"team-greedy{number}.j2")
    return folder
