"""A pddl agent's process starts without what it never uses.

Every tournament game with the pddl agent starts an `rcll-agent pddl`
process: it reads the packaged action mapping without PyYAML (its lines are
plain) and imports pyperplan's searches only for a planner that uses them
(`pyperplan.search` imports subprocess). The reader must give what PyYAML
gives, and leave everything else to PyYAML.
"""

from __future__ import annotations

import importlib.resources
import subprocess
import sys

import pytest
import yaml

from sim_ctrl.agents.pddl.mapping import PACKAGED_MAPPING, ActionMapping, _plain_entries


def test_the_packaged_mapping_reads_as_pyyaml_reads_it() -> None:
    resource = importlib.resources.files("sim_ctrl.agents.pddl").joinpath(PACKAGED_MAPPING)
    text = resource.read_text(encoding="utf-8")
    entries = _plain_entries(text)
    assert entries is not None and entries == yaml.safe_load(text)
    assert ActionMapping.packaged().operators == tuple(sorted(entries))


@pytest.mark.parametrize(
    "text",
    [
        'move: "ppgoto{place=?(to)S}"\n',  # double quotes
        "move: 'ppgoto{place=?(to)S}'  # a comment\n",
        "move: 'it''s'\n",  # an escaped quote
        "  move: 'ppgoto{place=?(to)S}'\n",  # indented
        "move: 'a'\nmove: 'b'\n",  # the same key twice
        "on: 'ppgoto{place=?(to)S}'\n",  # a YAML 1.1 boolean
        "---\nmove: 'ppgoto{place=?(to)S}'\n",
        "",
    ],
)
def test_anything_else_is_left_to_pyyaml(text: str) -> None:
    assert _plain_entries(text) is None


def test_a_mapping_beyond_plain_lines_still_loads_with_pyyaml() -> None:
    text = "move: \"ppgoto{place=?(to)S}\"  # quoted twice\nwp-discard: 'ax12gripper{}'\n"
    mapping = ActionMapping.from_yaml(text)
    assert mapping.translate("move", {"to": "c-bs-i"}) == 'ppgoto{place="C-BS-I"}'


def test_a_pddl_agent_imports_neither_yaml_nor_pyperplans_searches() -> None:
    problem = (
        "(define (problem p) (:domain rcll-production-strips) (:objects r-1 - robot)"
        " (:init (can-hold r-1)) (:goal (and (can-hold r-1))))"
    )
    check = (
        "import sys\n"
        "from sim_ctrl.agents import make_agent\n"
        f"assert make_agent('pddl').planner.plan({problem!r}) == []\n"
        "print(' '.join(m for m in ('yaml', 'pyperplan.search', 'subprocess') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True, check=True)
    assert out.stdout.split() == []
