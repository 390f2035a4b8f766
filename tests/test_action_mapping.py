"""Tests of `sim_ctrl.agents.pddl.mapping`: PDDL actions to skill strings."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from sim_ctrl.agents.pddl.mapping import MODIFIERS, ActionMapping, MappingError
from sim_ctrl.sim.skills import SkillCall, parse_and_validate

# --- rc11-sim-ctrl's examples -------------------------------------------

SEED_MOVE = "ppgoto{place=?(to)S}"
# rc11-sim-ctrl's enter-field template, read as intended (see the module's note on
# the PDF's typography).
SEED_ENTER_FIELD = "drive_into_field{team=?(team-color)S, wait=?(r/R-1/0.0/|/R-2/3.0/|/R-3/6.0/)f}"


def translate(template: str, args: dict[str, str], operator: str = "op") -> str:
    return ActionMapping({operator: template}).translate(operator, args)


def test_seed_move_example() -> None:
    # (move R-1 START C-BS-I) -> ppgoto{place="C-BS-I"}; ROSPlan
    # passes the values in lower case.
    mapping = ActionMapping({"move": SEED_MOVE})
    args = {"r": "r-1", "from": "start", "to": "c-bs-i"}
    assert mapping.translate("move", args) == 'ppgoto{place="C-BS-I"}'


@pytest.mark.parametrize(
    ("robot", "wait"),
    [("r-1", "0.0"), ("r-2", "3.0"), ("r-3", "6.0")],
)
def test_seed_enter_field_example(robot: str, wait: str) -> None:
    # (enter-field R-1 CYAN) -> drive_into_field{team="CYAN", wait=0.0},
    # R-2 -> wait=3.0.
    mapping = ActionMapping({"enter-field": SEED_ENTER_FIELD})
    skill = mapping.translate("enter-field", {"r": robot, "team-color": "cyan"})
    assert skill == f'drive_into_field{{team="CYAN", wait={wait}}}'


@pytest.mark.parametrize(
    "template",
    [
        # As the PDF typesets it: a space after "?" and "||" for "|/".
        "drive_into_field{team=? (team-color)S, wait=? (r||R-1/0.0/||R-2/3.0/||R-3/6.0/)f}",
        # As Fawkes' ActionSkillMapping writes it: every step opens with "|/".
        "drive_into_field{team=?(team-color)S, wait=?(r|/R-1/0.0/|/R-2/3.0/|/R-3/6.0/)f}",
    ],
)
def test_other_spellings_of_the_seed_example(template: str) -> None:
    mapping = ActionMapping({"enter-field": template})
    skill = mapping.translate("enter-field", {"r": "r-2", "team-color": "cyan"})
    assert skill == 'drive_into_field{team="CYAN", wait=3.0}'


def test_a_parameter_may_be_used_twice_and_extra_parameters_are_ignored() -> None:
    skill = translate("x{a=?(v)s, b=?(v)Y}", {"v": "c-bs", "unused": "z"})
    assert skill == 'x{a="c-bs", b=C-BS}'


def test_text_without_substitutions_is_copied() -> None:
    assert translate('ax12gripper{command="OPEN"}', {"r": "r-1"}) == 'ax12gripper{command="OPEN"}'
    # A "?" not followed by "(" is plain text.
    assert translate("a?b ? c?", {}) == "a?b ? c?"


# --- modifiers -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("modifier", "value", "expected"),
    [
        ("s", "c-Bs-i", '"c-Bs-i"'),
        ("S", "c-bs-i", '"C-BS-I"'),
        ("y", "c-Bs-i", "c-Bs-i"),
        ("Y", "c-bs-i", "C-BS-I"),
        ("i", "3", "3"),
        ("i", "-42", "-42"),
        ("i", "3.0", "3"),
        ("i", "3.7", "3"),
        ("i", "-3.7", "-3"),
        ("i", " 7 ", "7"),
        ("i", "123456789012345678901234567890", "123456789012345678901234567890"),
        ("f", "0", "0.0"),
        ("f", "3", "3.0"),
        ("f", "6.5", "6.5"),
        ("f", "-1.25", "-1.25"),
        ("f", "1e3", "1000.0"),
    ],
)
def test_modifiers(modifier: str, value: str, expected: str) -> None:
    assert translate(f"?(v){modifier}", {"v": value}) == expected


def test_every_modifier_is_covered() -> None:
    assert set(MODIFIERS) == set("sSyYif")


def test_values_are_not_lower_cased() -> None:
    # ROSPlan lower-cases values; the mapping itself leaves them alone.
    assert translate("?(v)s ?(v)y", {"v": "MiXeD"}) == '"MiXeD" MiXeD'


# --- regex chains ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("template", "value", "expected"),
    [
        # Every match is replaced, as std::regex_replace does.
        ("?(v/-/_/)y", "c-bs-i", "c_bs_i"),
        # $& is the whole match.
        ("?(v/bs/<$&>/)y", "c-bs-i", "c-<bs>-i"),
        # $$ is a dollar sign.
        ("?(v/bs/$$/)y", "c-bs-i", "c-$-i"),
        # $1 is the first group; an unmatched group gives "".
        ("?(v/^(c)-(x)?(bs)-i$/$1$2$3/)y", "c-bs-i", "cbs"),
        # Before and after the match.
        ("?(v/bs/[$`,$']/)y", "c-bs-i", "c-[c-,-i]-i"),
        # A backslash in the replacement is literal, not a Python escape.
        (r"?(v/bs/\1\n/)y", "c-bs-i", r"c-\1\n-i"),
        # A "$" before anything else, or at the end, is literal.
        ("?(v/bs/$x$/)y", "c-bs-i", "c-$x$-i"),
        # $0 is not a group.
        ("?(v/bs/$0/)y", "c-bs-i", "c-$0-i"),
    ],
)
def test_regex_replacement(template: str, value: str, expected: str) -> None:
    assert translate(template, {"v": value}) == expected


TWELVE_GROUPS = "/" + "".join(f"({c})" for c in "abcdefghijkl") + "/"


def test_two_digit_group_is_used_when_it_exists() -> None:
    assert translate(f"?(v{TWELVE_GROUPS}$12/)y", {"v": "abcdefghijkl"}) == "l"
    assert translate(f"?(v{TWELVE_GROUPS}$01/)y", {"v": "abcdefghijkl"}) == "a"


def test_one_digit_group_then_a_literal_digit_when_the_two_digit_group_does_not_exist() -> None:
    # ECMAScript: "$12" with fewer than 12 groups is group 1 followed by "2".
    assert translate("?(v/(a)(b)/$12/)y", {"v": "ab"}) == "a2"
    assert translate("?(v/(a)(b)/$21/)y", {"v": "ab"}) == "b1"


def test_group_beyond_the_pattern_stays_literal() -> None:
    assert translate("?(v/(a)/$2/)y", {"v": "a"}) == "$2"
    assert translate("?(v/a/$1/)y", {"v": "a"}) == "$1"


def test_matching_ignores_case() -> None:
    # matching is case-insensitive, as PDDL is.
    assert translate("?(v/R-1/0.0/)f", {"v": "r-1"}) == "0.0"
    assert translate("?(v/c-bs/X/)y", {"v": "C-BS-I"}) == "X-I"


def test_chain_steps_apply_in_order() -> None:
    # Step 2 sees what step 1 produced, step 3 what step 2 produced.
    assert translate("?(v/a/b/|/b/c/|/c/d/)y", {"v": "a"}) == "d"
    assert translate("?(v/c/d/|/b/c/|/a/b/)y", {"v": "a"}) == "b"


def test_chain_then_modifier() -> None:
    assert translate("?(v/-i$//|/^c-//)S", {"v": "c-bs-i"}) == '"BS"'
    assert translate("?(v/^r-([0-9])$/$1/)i", {"v": "r-3"}) == "3"


# --- errors --------------------------------------------------------------------------


def test_unknown_operator_lists_the_known_ones() -> None:
    mapping = ActionMapping({"move": SEED_MOVE, "enter-field": SEED_ENTER_FIELD})
    with pytest.raises(MappingError, match=r"'fly'.*known operators: enter-field, move"):
        mapping.translate("fly", {})


def test_missing_parameter_lists_the_given_ones() -> None:
    mapping = ActionMapping({"move": SEED_MOVE})
    with pytest.raises(MappingError) as err:
        mapping.translate("move", {"r": "r-1", "from": "start"})
    message = str(err.value)
    assert "'move'" in message
    assert SEED_MOVE in message
    assert "no value for parameter 'to'" in message
    assert "parameters given: from, r" in message


@pytest.mark.parametrize(
    ("template", "problem"),
    [
        ("x{a=?(v)q}", "unknown modifier 'q'"),
        ("x{a=?(v)", "missing modifier"),
        ("x{a=?(v", "never closed"),
        ("x{a=?(", "unterminated substitution: expected a parameter name"),
        ("x{a=?(?v)s}", "expected a parameter name"),
        ("x{a=?(v/a/b", "never closed"),
        ("x{a=?(v/a", "never closed"),
        ("x{a=?(v/a/b/)", "missing modifier"),
        ("x{a=?(v/a/b/c/d/)s}", "expected ')' or a regex step"),
        ("x{a=?(v/a|b/c/)s}", "contains '|'"),
        ("x{a=?(v/a/b|c/)s}", "contains '|'"),
        ("x{a=?(v//b/)s}", "empty pattern"),
        ("x{a=?(v/(a/b/)s}", "bad regular expression '(a'"),
        ("x{a=?(v/[/b/)s}", "bad regular expression"),
    ],
)
def test_malformed_templates_fail_when_the_mapping_is_built(template: str, problem: str) -> None:
    with pytest.raises(MappingError, match=re.escape(problem)) as err:
        ActionMapping({"op": template})
    assert "'op'" in str(err.value)
    assert repr(template) in str(err.value)


def test_bad_regex_keeps_the_re_error() -> None:
    with pytest.raises(MappingError) as err:
        ActionMapping({"op": "?(v/(/x/)s"})
    assert err.value.__cause__ is not None
    assert type(err.value.__cause__).__name__ == "error"


@pytest.mark.parametrize(
    ("modifier", "value"),
    [("i", "r-1"), ("i", ""), ("i", "nan"), ("i", "1_000"), ("f", "c-bs"), ("f", "inf")],
)
def test_value_that_is_not_a_number(modifier: str, value: str) -> None:
    template = f"x{{wait=?(v){modifier}}}"
    with pytest.raises(MappingError, match="cannot convert") as err:
        translate(template, {"v": value}, operator="enter-field")
    assert "'enter-field'" in str(err.value)
    assert repr(template) in str(err.value)


def test_unmatched_chain_leaves_a_value_that_is_not_a_number() -> None:
    mapping = ActionMapping({"enter-field": SEED_ENTER_FIELD})
    with pytest.raises(MappingError, match="cannot convert 'r-4' to a float"):
        mapping.translate("enter-field", {"r": "r-4", "team-color": "cyan"})


@pytest.mark.parametrize(
    ("templates", "problem"),
    [
        ({"Move": SEED_MOVE}, "lower case"),
        ({"": SEED_MOVE}, "non-empty"),
        ({"move": 3}, "must be a string"),
        ({"move": None}, "must be a string"),
    ],
)
def test_bad_entries(templates: dict[str, str], problem: str) -> None:
    with pytest.raises(MappingError, match=problem):
        ActionMapping(templates)


def test_is_a_value_error() -> None:
    assert issubclass(MappingError, ValueError)


# --- YAML ----------------------------------------------------------------------------


def test_from_yaml_reads_the_seed_style_config() -> None:
    text = (
        "move: ppgoto{place=?(to)S}\n"
        "enter-field: |\n"
        "  drive_into_field{team=?(team-color)S, wait=?(r/R-1/0.0/|/R-2/3.0/|/R-3/6.0/)f}\n"
    )
    mapping = ActionMapping.from_yaml(text)
    assert mapping.operators == ("enter-field", "move")
    assert mapping.translate("move", {"to": "c-bs-i"}) == 'ppgoto{place="C-BS-I"}'
    # A "|" block keeps its final newline, as rc11-sim-ctrl's config would.
    skill = mapping.translate("enter-field", {"r": "r-2", "team-color": "cyan"})
    assert skill == 'drive_into_field{team="CYAN", wait=3.0}\n'


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("move: [unclosed\n", "not valid YAML"),
        ("- move\n", "expected a mapping"),
        ("", "expected a mapping"),
        ("move: ?(to)q\n", "unknown modifier"),
        ("move:\n", "must be a string"),
    ],
)
def test_from_yaml_errors(text: str, problem: str) -> None:
    with pytest.raises(MappingError, match=problem) as err:
        ActionMapping.from_yaml(text, source="mine.yaml")
    assert str(err.value).startswith("mine.yaml: ")


def test_load(tmp_path: Path) -> None:
    path = tmp_path / "mapping.yaml"
    path.write_text("move: 'ppgoto{place=?(to)S}'\n", encoding="utf-8")
    assert ActionMapping.load(path).translate("move", {"to": "c-bs-i"}) == 'ppgoto{place="C-BS-I"}'
    with pytest.raises(MappingError, match="cannot read action mapping"):
        ActionMapping.load(tmp_path / "missing.yaml")


# --- the packaged mapping --------------------------------------------------------------

# One grounded action per operator of our domain, values in lower case as
# ROSPlan passes them, and the call the robot should receive.
DOMAIN_ACTIONS = [
    (
        "enter-field",
        {"r": "r-2", "team-color": "magenta"},
        SkillCall("drive_into_field", {"team": "MAGENTA", "wait": 3.0}),
    ),
    (
        "move",
        {"r": "r-1", "from": "start", "to": "c-bs-i"},
        SkillCall("ppgoto", {"place": "C-BS-I"}),
    ),
    (
        "wp-get-shelf",
        {"r": "r-1", "cc": "ccg1", "m": "c-cs1", "spot": "left"},
        SkillCall("get_product_from", {"place": "C-CS1", "shelf": "LEFT"}),
    ),
    (
        "wp-get",
        {"r": "r-1", "wp": "wp1", "m": "c-bs", "side": "output"},
        SkillCall("get_product_from", {"place": "C-BS", "side": "output"}),
    ),
    (
        "wp-put",
        {"r": "r-1", "wp": "wp1", "m": "c-cs1"},
        SkillCall("bring_product_to", {"place": "C-CS1", "side": "input", "slide": False}),
    ),
    (
        "wp-put-slide-cc",
        {"r": "r-3", "wp": "ccg1", "m": "c-rs1", "rs-before": "zero", "rs-after": "one"},
        SkillCall("bring_product_to", {"place": "C-RS1", "side": "input", "slide": True}),
    ),
    (
        "wp-discard",
        {"r": "r-1", "cc": "ccg1"},
        SkillCall("ax12gripper", {"command": "OPEN"}),
    ),
]

# The parameters of each operator of our domain.
DOMAIN_PARAMETERS = {
    "enter-field": {"r", "team-color"},
    "move": {"r", "from", "to"},
    "wp-get-shelf": {"r", "cc", "m", "spot"},
    "wp-get": {"r", "wp", "m", "side"},
    "wp-put": {"r", "wp", "m"},
    "wp-put-slide-cc": {"r", "wp", "m", "rs-before", "rs-after"},
    "wp-discard": {"r", "cc"},
}


def test_packaged_mapping_covers_the_domain_and_no_prepare_actions() -> None:
    mapping = ActionMapping.packaged()
    assert set(mapping.operators) == set(DOMAIN_PARAMETERS)
    for operator, parameters in DOMAIN_PARAMETERS.items():
        assert mapping.variables(operator) <= parameters, operator
    assert not any(operator.startswith("prepare-") for operator in mapping)


@pytest.mark.parametrize(
    ("operator", "args", "expected"), DOMAIN_ACTIONS, ids=[a[0] for a in DOMAIN_ACTIONS]
)
def test_packaged_mapping_gives_valid_skill_strings(
    operator: str, args: dict[str, str], expected: SkillCall
) -> None:
    skill = ActionMapping.packaged().translate(operator, args)
    assert parse_and_validate(skill) == expected


@pytest.mark.parametrize(("robot", "wait"), [("r-1", 0.0), ("r-2", 3.0), ("r-3", 6.0)])
def test_packaged_enter_field_staggers_the_robots(robot: str, wait: float) -> None:
    skill = ActionMapping.packaged().translate("enter-field", {"r": robot, "team-color": "cyan"})
    assert parse_and_validate(skill).args["wait"] == wait
