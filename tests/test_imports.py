"""The game's processes do not import what they never use.

Every tournament game starts four Python processes (rcll-refbox, run-game and
an rcll-agent per team), and `sim-ctrl play` is the quick way to play one:
importing template rendering (jinja2), schema validation (jsonschema,
kubernetes-validate) or the heavy clients in them costs CPU on every game.
Measure with `python -X importtime -c "import sim_ctrl.cli.refbox"`.
"""

from __future__ import annotations

import subprocess
import sys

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
