"""The game's processes do not import what they never use.

Every tournament game starts four Python processes (rcll-refbox, run-game and
an rcll-agent per team), and `sim-ctrl play` is the quick way to play one:
importing template rendering (jinja2), schema validation (jsonschema,
kubernetes-validate) or the heavy clients in them costs CPU on every game.
Measure with `python -X importtime -c "import sim_ctrl.cli.refbox"`.
"""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

HEAVY = ("jinja2", "jsonschema", "kubernetes_validate", "numpy", "docker", "kubernetes", "pymongo")
GAME_ONLY = ("yaml", "platformdirs")
"""Also left out of a game's processes (not of `sim-ctrl`): yaml reads only a refbox
--config file, platformdirs finds only the default store and logs folder."""
GAME_MODULES = ["sim_ctrl.cli.refbox", "sim_ctrl.cli.rungame", "sim_ctrl.cli.agent"]


def loaded_by(module: str, candidates: tuple[str, ...]) -> list[str]:
    """Which of `candidates` a fresh interpreter has in sys.modules after importing `module`."""
    check = f"import sys, {module}; print(' '.join(m for m in {candidates!r} if m in sys.modules))"
    return subprocess.run(
        [sys.executable, "-c", check], capture_output=True, text=True, check=True
    ).stdout.split()


@pytest.mark.parametrize("module", [*GAME_MODULES, "sim_ctrl.cli.main"])
def test_game_processes_do_not_import_heavy_modules(module: str) -> None:
    # sim_ctrl.cli.main is `sim-ctrl play` (and every other sim-ctrl command).
    loaded = loaded_by(module, HEAVY)
    assert loaded == [], f"importing {module} loads {', '.join(loaded)}: import them lazily"


@pytest.mark.parametrize("module", GAME_MODULES)
def test_game_processes_do_not_import_what_only_a_config_needs(module: str) -> None:
    loaded = loaded_by(module, GAME_ONLY)
    assert loaded == [], f"importing {module} loads {', '.join(loaded)}: import them lazily"


# ---- what the processes of a game import, as they run ---------------------------------
BIN = Path(sys.executable).parent
GAME_TIMEOUT = 60.0
"""Wall seconds the game of the test below may take (it takes about one)."""
NEVER_IN_A_GAME = ("typer", *HEAVY, *GAME_ONLY)
"""typer builds a command's help and words its usage errors; a game's plain command
lines take sim_ctrl.cli.fastpath and never import it (about 25 ms of CPU a process)."""


def top_level_imports(importtime: str) -> set[str]:
    """The top-level modules in a `python -X importtime` log."""
    return {
        line.rsplit("|", 1)[1].strip().split(".")[0]
        for line in importtime.splitlines()
        if line.startswith("import time:") and "|" in line
    }


def test_a_games_processes_import_neither_typer_nor_heavy_modules(tmp_path: Path) -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = str(probe.getsockname()[1])
    python = [sys.executable, "-X", "importtime"]
    refbox = [*python, str(BIN / "rcll-refbox"), "--team-cyan", "A", "--key-cyan", "ka"]
    refbox += ["--seed", "1", "--port", port, "--start", "manual", "--control-key", "kc"]
    refbox += ["--rule", "production_time=60", "--report", str(tmp_path / "report.json")]
    agent = [*python, str(BIN / "rcll-agent"), "idle", "--team-cyan", "A", "--key", "ka"]
    agent += ["--port", port, "--connect-timeout", "30"]
    controller = [*python, str(BIN / "run-game"), "--port", port, "--key", "kc"]
    controller += ["--connect-timeout", "30", "--start-timeout", "30"]
    processes = [
        subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for c in (refbox, agent, controller)
    ]
    try:
        outputs = [p.communicate(timeout=GAME_TIMEOUT) for p in processes]
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()
                process.communicate()
    for name, process, (_, err) in zip(
        ("rcll-refbox", "rcll-agent", "run-game"), processes, outputs, strict=True
    ):
        assert process.returncode == 0, f"{name}: {err[-2000:]}"
        loaded = sorted(top_level_imports(err) & set(NEVER_IN_A_GAME))
        assert loaded == [], f"{name} imported {', '.join(loaded)} in a game: import lazily"
