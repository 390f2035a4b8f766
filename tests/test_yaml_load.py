"""`sim_ctrl.jobs.render._load_all`, the quick way rendered manifests are
loaded: the very objects (and errors) of `yaml.load_all` with PyYAML's
safe loader, for plain block YAML and for everything it leaves to PyYAML."""

from __future__ import annotations

from typing import Any

import pytest
import yaml

from sim_ctrl.config import default_templates_dir
from sim_ctrl.jobs.render import TemplateRenderer, _load_all, _SafeLoader

SAMPLES = [
    "a: 1\nb: [1, 2.5, true, null, ~, 2020-01-01, '0x10', 0x10, 1_000, .inf, -.5e3]\n---\n- x\n",
    "",
    "---\n",
    "a:\n",
    "- - - 1\n",
    "{1: a, 1.5: b, true: c, null: d, '2': e}\n",
    "a: 'it''s'\nb: \"\\u00e9\\n\"\nc: |\n  multi\n  line\nd: >\n  folded\n",
    "x: 1\nx: 2\n",
    "a: &x [1]\nb: *x\n",  # an alias: PyYAML shares the list
    "a: !!str 5\nb: !!float 1\n",  # explicit tags
    "base: &b {x: 1}\nmore:\n  <<: *b\n  y: 2\n",  # a merge key
    "? [1, 2]\n: unhashable\n",  # PyYAML's error
    "a: [1, 2\n",  # invalid YAML
]


def load(text: str) -> Any:
    try:
        return list(yaml.load_all(text, Loader=_SafeLoader))
    except yaml.YAMLError as error:
        return type(error), str(error)


def quick(text: str) -> Any:
    try:
        return _load_all(text)
    except yaml.YAMLError as error:
        return type(error), str(error)


@pytest.mark.parametrize("text", SAMPLES)
def test_the_same_objects_as_pyyaml(text: str) -> None:
    expected, got = load(text), quick(text)
    assert got == expected
    assert repr(got) == repr(expected)  # types too: 1 and 1.0 and True compare equal


def test_the_shipped_templates_load_as_with_pyyaml() -> None:
    renderer = TemplateRenderer(default_templates_dir())
    params = renderer.render_parameters("T", "greedy", "pddl")
    texts = [params.parameter_doc_yaml]
    for param in params.template_parameters:
        context = {"namespace": "ns", "job_name": "T:000001:greedy-vs-pddl", "game_seed": 5}
        texts.append(
            renderer._render(
                param.template + ".yaml.j2", {**param.vars, **context, "control_key": "0" * 32}
            )
        )
    for text in texts:
        assert repr(_load_all(text)) == repr(load(text))
