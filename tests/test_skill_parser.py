"""Tests of `sim_ctrl.sim.skills`: the skill strings robots execute."""

from __future__ import annotations

import pickle

import pytest

from sim_ctrl.sim.skills import (
    KNOWN_SKILLS,
    MAX_SKILL_LENGTH,
    SkillArgumentError,
    SkillCall,
    SkillError,
    SkillSyntaxError,
    parse_and_validate,
    parse_skill,
    validate_skill,
)

# --- rc11-sim-ctrl's examples -----------------------------------------------------

SEED_EXAMPLES = [
    ('drive_into_field{team="CYAN", wait=3.0}', "drive_into_field", {"team": "CYAN", "wait": 3.0}),
    ('ppgoto{place="C-BS-I"}', "ppgoto", {"place": "C-BS-I"}),
    (
        'get_product_from{place="C-BS", side="output"}',
        "get_product_from",
        {"place": "C-BS", "side": "output"},
    ),
    (
        'get_product_from{place="C-CS1", shelf="LEFT"}',
        "get_product_from",
        {"place": "C-CS1", "shelf": "LEFT"},
    ),
    (
        'bring_product_to{place="C-RS1", side="input"}',
        "bring_product_to",
        {"place": "C-RS1", "side": "input"},
    ),
    (
        'bring_product_to{place="C-RS1", side="input", slide=true}',
        "bring_product_to",
        {"place": "C-RS1", "side": "input", "slide": True},
    ),
    ('ax12gripper{command="OPEN"}', "ax12gripper", {"command": "OPEN"}),
]


@pytest.mark.parametrize(("text", "name", "args"), SEED_EXAMPLES)
def test_seed_examples_parse_and_round_trip(text: str, name: str, args: dict[str, object]) -> None:
    """Every example parses to the expected call and prints back verbatim."""
    call = parse_skill(text)
    assert call == SkillCall(name, args)  # type: ignore[arg-type]
    assert str(call) == text
    assert parse_skill(str(call)) == call


@pytest.mark.parametrize(("text", "name", "args"), SEED_EXAMPLES)
def test_seed_examples_validate(text: str, name: str, args: dict[str, object]) -> None:
    """Every example is a valid call; validating it again changes nothing."""
    call = parse_and_validate(text)
    assert call.name == name
    for key, value in args.items():
        assert call.args[key] == value
    assert validate_skill(call) == call
    assert parse_and_validate(str(call)) == call


def test_known_skills_are_the_seed_skills() -> None:
    """KNOWN_SKILLS is exactly the skill table of docs/protocol.md."""
    assert {
        "ppgoto",
        "drive_into_field",
        "ax12gripper",
        "get_product_from",
        "bring_product_to",
    } == KNOWN_SKILLS


# --- lexical details ---------------------------------------------------------


@pytest.mark.parametrize(
    "text",
    [
        ' \t ppgoto \n{ place = "C-BS-I" } \n',
        'ppgoto{place="C-BS-I",}',
        'ppgoto{place="C-BS-I";}',
        "ppgoto{place='C-BS-I'}",
        "ppgoto{\r\n\tplace\f=\v'C-BS-I'\r\n}",
    ],
)
def test_whitespace_separators_and_quotes(text: str) -> None:
    """strings are Lua: whitespace, ';', trailing separators and ' quotes are fine."""
    assert parse_skill(text) == SkillCall("ppgoto", {"place": "C-BS-I"})


def test_semicolon_separates_arguments() -> None:
    """Lua table constructors (docs/protocol.md) separate fields with ',' or ';', mixed freely."""
    call = parse_skill('bring_product_to{place="C-RS1"; side="input", slide=false;}')
    assert call.args == {"place": "C-RS1", "side": "input", "slide": False}


def test_empty_argument_list() -> None:
    """A call with no arguments parses (validation then finds what is missing)."""
    assert parse_skill("ppgoto{}") == SkillCall("ppgoto", {})
    assert parse_skill("ppgoto { }") == SkillCall("ppgoto", {})


@pytest.mark.parametrize(
    ("literal", "value"),
    [
        (r'"a\"b"', 'a"b'),
        (r"'a\'b'", "a'b"),
        (r'"a\\b"', "a\\b"),
        (r'"a\nb"', "a\nb"),
        (r'"a\tb"', "a\tb"),
        (r'"a\rb"', "a\rb"),
        ('"it\'s"', "it's"),
        ("'say \"hi\"'", 'say "hi"'),
        ('""', ""),
    ],
)
def test_string_escapes(literal: str, value: str) -> None:
    """string arguments take Lua's quote, backslash and control escapes."""
    call = parse_skill(f"ppgoto{{place={literal}}}")
    assert call.args["place"] == value
    assert parse_skill(str(call)) == call


@pytest.mark.parametrize(
    ("literal", "value"),
    [
        ("3", 3),
        ("-3", -3),
        ("007", 7),
        ("3.0", 3.0),
        ("-0.25", -0.25),
        ("1e3", 1000.0),
        ("1E3", 1000.0),
        ("2.5e-1", 0.25),
        ("1e+2", 100.0),
    ],
)
def test_numbers(literal: str, value: float) -> None:
    """numbers: an int without '.' or exponent, a float otherwise."""
    parsed = parse_skill(f"drive_into_field{{wait={literal}}}").args["wait"]
    assert parsed == value
    assert type(parsed) is type(value)


def test_booleans() -> None:
    """docs/protocol.md `slide=true`: true and false are Lua booleans, not strings."""
    assert parse_skill("x{a=true, b=false}").args == {"a": True, "b": False}


@pytest.mark.parametrize(
    "call",
    [
        SkillCall("ppgoto", {"place": "quote \" backslash \\ newline \n tab \t cr \r single '"}),
        SkillCall("drive_into_field", {"team": "CYAN", "wait": 1e-05}),
        SkillCall("drive_into_field", {"team": "CYAN", "wait": 1e20}),
        SkillCall("drive_into_field", {"wait": -0.0}),
        SkillCall("x", {"a": -7, "b": True, "c": False, "d": "", "e": 0.1}),
    ],
)
def test_str_always_parses_back(call: SkillCall) -> None:
    """str() of any call is a skill string that parses back to an equal call."""
    assert parse_skill(str(call)) == call


# --- syntax errors -----------------------------------------------------------


def test_syntax_error_message_points_at_the_token() -> None:
    """A malformed string names the reason, the column and shows a caret."""
    with pytest.raises(SkillSyntaxError) as caught:
        parse_skill('ppgoto{place "C-BS-I"}')
    err = caught.value
    assert err.position == 13
    assert err.reason == "expected '=' after argument name 'place'"
    assert err.text == 'ppgoto{place "C-BS-I"}'
    assert str(err) == (
        "expected '=' after argument name 'place' at column 14\n"
        '  ppgoto{place "C-BS-I"}\n'
        "               ^"
    )


@pytest.mark.parametrize(
    ("text", "position", "reason_part"),
    [
        ("", 0, "empty skill string"),
        ("   ", 3, "empty skill string"),
        ('1ppgoto{place="x"}', 0, "expected a skill name"),
        ('{place="x"}', 0, "expected a skill name"),
        ('ppgoto(place="x")', 6, "expected '{' after skill name 'ppgoto'"),
        ('ppgoto"x"', 6, "expected '{'"),
        ("ppgoto", 6, "expected '{'"),
        ('ppgoto{place "x"}', 13, "expected '=' after argument name 'place'"),
        ('ppgoto{"x"}', 7, "expected an argument name or '}'"),
        ('ppgoto{place="x",,}', 17, "expected an argument name or '}'"),
        ('ppgoto{,place="x"}', 7, "expected an argument name or '}'"),
        ('ppgoto{["place"]="x"}', 7, "expected an argument name or '}'"),
        ('ppgoto{place="x"', 16, "expected ',', ';' or '}' after the value of 'place'"),
        ('ppgoto{place="x" side="y"}', 17, "expected ',', ';' or '}'"),
        ('ppgoto{place="x"}}', 17, "unexpected text after the closing '}'"),
        ('ppgoto{place="x"} ppgoto{}', 18, "unexpected text after the closing '}'"),
        ("ppgoto{place=}", 13, "expected a value for 'place'"),
        ("ppgoto{place=", 13, "expected a value for 'place'"),
        ("ppgoto{place=C-BS}", 13, "bare word 'C' is not a value"),
        ("ppgoto{place=nil}", 13, "bare word 'nil' is not a value"),
        ("ppgoto{place={}}", 13, "nested tables are not supported"),
        ("drive_into_field{wait=.5}", 22, "a number must start with a digit"),
        ("drive_into_field{wait=+5}", 22, "expected a value for 'wait'"),
        ('ppgoto{place="C-BS}', 13, "unterminated string"),
        ("ppgoto{place='C-BS\"}", 13, "unterminated string"),
        ('ppgoto{place="C-BS\\', 13, "unterminated string"),
        ('ppgoto{place="C-\nBS"}', 16, "line break inside a string"),
        ('ppgoto{place="C\\x"}', 15, "unknown escape '\\x'"),
        ("drive_into_field{wait=-}", 23, "expected a digit after '-'"),
        ("drive_into_field{wait=- 3}", 23, "expected a digit after '-'"),
        ("drive_into_field{wait=3.}", 24, "expected a digit after the decimal point"),
        ("drive_into_field{wait=3e}", 24, "expected a digit in the exponent"),
        ("drive_into_field{wait=3e+}", 25, "expected a digit in the exponent"),
        ("drive_into_field{wait=3s}", 23, "unexpected 's' in number '3'"),
        ("drive_into_field{wait=0x10}", 23, "unexpected 'x' in number '0'"),
        ("drive_into_field{wait=1.2.3}", 25, "unexpected '.' in number '1.2'"),
        ("drive_into_field{wait=1e999}", 22, "number '1e999' is too large"),
        ("ppgoto{place²=1}", 12, "expected '=' after argument name 'place'"),
        ("drive_into_field{wait=²}", 22, "expected a value for 'wait'"),
    ],
)
def test_syntax_errors_point_at_the_bad_token(text: str, position: int, reason_part: str) -> None:
    """Each kind of malformed string fails with the exact offending position."""
    with pytest.raises(SkillSyntaxError) as caught:
        parse_skill(text)
    err = caught.value
    assert err.position == position
    assert reason_part in err.reason
    assert err.text == text
    assert f"at column {position + 1}\n" in str(err)
    caret_line = str(err).splitlines()[-1]
    assert caret_line == " " * (2 + position) + "^"


def test_syntax_error_at_the_end_says_so() -> None:
    """A string cut short reports the end of the text, caret just past it."""
    with pytest.raises(SkillSyntaxError) as caught:
        parse_skill('ppgoto{place="x"')
    assert caught.value.reason.endswith("found the end of the text")
    assert str(caught.value).splitlines()[1] == '  ppgoto{place="x"'


def test_syntax_error_display_keeps_the_caret_aligned_over_line_breaks() -> None:
    """Whitespace in a string is shown as one space each, so the caret lines up."""
    with pytest.raises(SkillSyntaxError) as caught:
        parse_skill('ppgoto{\n\tplace "x"}')
    _, line, caret = str(caught.value).splitlines()
    assert line == '  ppgoto{  place "x"}'
    assert caret.index("^") == line.index('"')


def test_duplicate_argument_is_an_argument_error() -> None:
    """An argument given twice is a SkillArgumentError naming skill and argument."""
    with pytest.raises(SkillArgumentError) as caught:
        parse_skill('ppgoto{place="a", place="b"}')
    err = caught.value
    assert (err.skill, err.argument) == ("ppgoto", "place")
    assert "given twice" in str(err)
    assert "column 19" in str(err)


def test_non_string_is_a_skill_error() -> None:
    """A skill is a string; anything else is a SkillError, not a crash."""
    with pytest.raises(SkillError, match="must be a string, got int"):
        parse_skill(42)  # type: ignore[arg-type]


def test_errors_are_value_errors_and_pickle() -> None:
    """skill errors are ValueErrors and survive pickling (process pools)."""
    assert issubclass(SkillSyntaxError, SkillError)
    assert issubclass(SkillArgumentError, SkillError)
    assert issubclass(SkillError, ValueError)
    syntax = SkillSyntaxError("ppgoto{", 7, "expected an argument name or '}'")
    copy = pickle.loads(pickle.dumps(syntax))
    assert (copy.text, copy.position, copy.reason) == (syntax.text, 7, syntax.reason)
    assert str(copy) == str(syntax)
    argument = SkillArgumentError("ppgoto: bad", "ppgoto", "place")
    copy2 = pickle.loads(pickle.dumps(argument))
    assert (str(copy2), copy2.skill, copy2.argument) == ("ppgoto: bad", "ppgoto", "place")


# --- the length limit --------------------------------------------------------


def _padded(length: int) -> str:
    """A valid ppgoto string exactly `length` characters long."""
    head, tail = 'ppgoto{place="', '"}'
    return head + "x" * (length - len(head) - len(tail)) + tail


def test_length_limit_accepts_exactly_1024() -> None:
    """limits messages to 1 KB: a 1024-character skill string is fine."""
    text = _padded(MAX_SKILL_LENGTH)
    assert MAX_SKILL_LENGTH == 1024
    assert len(text) == 1024
    assert parse_and_validate(text).name == "ppgoto"


def test_length_limit_rejects_1025() -> None:
    """docs/protocol.md: one character over 1 KB is a syntax error at the first extra character."""
    text = _padded(MAX_SKILL_LENGTH + 1)
    with pytest.raises(SkillSyntaxError) as caught:
        parse_skill(text)
    assert caught.value.position == 1024
    assert "1025 characters" in caught.value.reason
    assert "1024" in caught.value.reason


def test_length_limit_message_is_short() -> None:
    """A huge string gives an excerpt around the caret, not the whole text."""
    text = "x" * 100_000
    with pytest.raises(SkillSyntaxError) as caught:
        parse_skill(text)
    _, line, caret = str(caught.value).splitlines()
    assert len(line) < 200
    assert line.startswith("  ...") and line.endswith("...")
    assert len(caret) < 200


# --- validation --------------------------------------------------------------


def _argument_error(text: str) -> SkillArgumentError:
    with pytest.raises(SkillArgumentError) as caught:
        parse_and_validate(text)
    return caught.value


def test_unknown_skill_lists_the_known_ones() -> None:
    """A skill not in docs/protocol.md is rejected with the list of known skills."""
    err = _argument_error('pgoto{place="C-BS-I"}')
    assert err.skill == "pgoto"
    assert err.argument is None
    for name in KNOWN_SKILLS:
        assert name in str(err)
    assert "did you mean 'ppgoto'" in str(err)


def test_skill_names_are_case_sensitive() -> None:
    """skill names are Lua identifiers: PPGOTO is not ppgoto."""
    assert "did you mean 'ppgoto'" in str(_argument_error('PPGOTO{place="x"}'))


def test_unknown_argument_lists_the_allowed_ones() -> None:
    """An argument the skill does not take is rejected, listing the allowed ones."""
    err = _argument_error('get_product_from{place="C-BS", sid="output"}')
    assert (err.skill, err.argument) == ("get_product_from", "sid")
    assert "allowed arguments: place, shelf, side" in str(err)
    assert "did you mean 'side'" in str(err)


@pytest.mark.parametrize(
    ("text", "argument"),
    [
        ("drive_into_field{wait=1}", "team"),
        ("ppgoto{}", "place"),
        ('get_product_from{side="input"}', "place"),
        ('bring_product_to{side="input"}', "place"),
        ('bring_product_to{place="C-RS1"}', "side"),
        ("ax12gripper{}", "command"),
    ],
)
def test_missing_required_argument(text: str, argument: str) -> None:
    """Every required argument must be given; the error names it."""
    err = _argument_error(text)
    assert err.argument == argument
    assert f"missing required argument {argument!r}" in str(err)
    assert str(err).startswith(f"{err.skill}: ")


# drive_into_field


@pytest.mark.parametrize("team", ["CYAN", "cyan", "Cyan", "MAGENTA", "magenta", "mAgEnTa"])
def test_drive_into_field_team_any_case(team: str) -> None:
    """drive_into_field: team is CYAN or MAGENTA, normalised to upper case."""
    call = parse_and_validate(f'drive_into_field{{team="{team}"}}')
    assert call.args["team"] == team.upper()


@pytest.mark.parametrize("team", ["BLUE", "", "C", "CYAN ", "cyan\t"])
def test_drive_into_field_team_must_be_a_team(team: str) -> None:
    """drive_into_field: any team other than CYAN/MAGENTA is rejected."""
    err = _argument_error(f"drive_into_field{{team='{team}'}}")
    assert err.argument == "team"
    assert "CYAN, MAGENTA" in str(err)


def test_drive_into_field_team_must_be_a_string() -> None:
    """drive_into_field: team is a string, not a number or boolean."""
    assert "got number 1" in str(_argument_error("drive_into_field{team=1}"))
    assert "got boolean true" in str(_argument_error("drive_into_field{team=true}"))


def test_drive_into_field_wait_defaults_to_zero() -> None:
    """drive_into_field: wait is optional, 0.0 seconds when left out."""
    call = parse_and_validate('drive_into_field{team="CYAN"}')
    assert call.args["wait"] == 0.0
    assert type(call.args["wait"]) is float
    assert str(call) == 'drive_into_field{team="CYAN", wait=0.0}'


@pytest.mark.parametrize(
    ("literal", "value"), [("0", 0.0), ("3", 3.0), ("2.5", 2.5), ("300", 300.0), ("-0.0", 0.0)]
)
def test_drive_into_field_wait_is_a_float_in_range(literal: str, value: float) -> None:
    """drive_into_field: wait is a real number of seconds, int or float, 0 to 300."""
    call = parse_and_validate(f'drive_into_field{{team="CYAN", wait={literal}}}')
    assert call.args["wait"] == value
    assert type(call.args["wait"]) is float
    assert str(call) == f'drive_into_field{{team="CYAN", wait={value!r}}}'


@pytest.mark.parametrize("literal", ["-1", "-0.001", "300.5", "301", "1e9", '"3"', "true"])
def test_drive_into_field_wait_rejected(literal: str) -> None:
    """drive_into_field: a wait that is negative, over 300 or not a number fails."""
    err = _argument_error(f'drive_into_field{{team="CYAN", wait={literal}}}')
    assert err.argument == "wait"
    assert "from 0 to 300" in str(err)


# ppgoto


def test_ppgoto_place_is_kept_verbatim() -> None:
    """ppgoto: place is any node name; existence is the simulator's concern."""
    call = parse_and_validate("ppgoto{place='no-such-node'}")
    assert call == SkillCall("ppgoto", {"place": "no-such-node"})


@pytest.mark.parametrize("literal", ['""', '"  "', "3", "true"])
def test_ppgoto_place_must_be_a_non_empty_string(literal: str) -> None:
    """ppgoto: place must be a non-empty string."""
    err = _argument_error(f"ppgoto{{place={literal}}}")
    assert (err.skill, err.argument) == ("ppgoto", "place")
    assert "non-empty string" in str(err)


# get_product_from


@pytest.mark.parametrize(("given", "expected"), [("left", "LEFT"), ("Middle", "MIDDLE")])
def test_get_product_from_shelf_upper_case(given: str, expected: str) -> None:
    """get_product_from: shelf is LEFT, MIDDLE or RIGHT, upper-cased."""
    call = parse_and_validate(f'get_product_from{{place="C-CS1", shelf="{given}"}}')
    assert call.args == {"place": "C-CS1", "shelf": expected}


@pytest.mark.parametrize(("given", "expected"), [("OUTPUT", "output"), ("Input", "input")])
def test_get_product_from_side_lower_case(given: str, expected: str) -> None:
    """get_product_from: side is input or output, lower-cased."""
    call = parse_and_validate(f'get_product_from{{place="C-BS", side="{given}"}}')
    assert call.args == {"place": "C-BS", "side": expected}


@pytest.mark.parametrize(
    ("args", "argument"),
    [('shelf="TOP"', "shelf"), ('side="middle"', "side"), ("shelf=1", "shelf")],
)
def test_get_product_from_bad_values(args: str, argument: str) -> None:
    """get_product_from: shelf and side take only their listed values."""
    err = _argument_error(f'get_product_from{{place="C-CS1", {args}}}')
    assert err.argument == argument
    assert "LEFT, MIDDLE, RIGHT" in str(err) or "input, output" in str(err)


@pytest.mark.parametrize(
    "text",
    [
        'get_product_from{place="C-CS1"}',
        'get_product_from{place="C-CS1", shelf="LEFT", side="input"}',
    ],
)
def test_get_product_from_needs_exactly_one_of_shelf_and_side(text: str) -> None:
    """get_product_from: either a shelf spot or a conveyor side, not both, not neither."""
    err = _argument_error(text)
    assert err.skill == "get_product_from"
    assert "exactly one of 'shelf'" in str(err)
    assert "'side'" in str(err)


# bring_product_to


def test_bring_product_to_slide_defaults_to_false() -> None:
    """bring_product_to: slide is optional and false when left out."""
    call = parse_and_validate('bring_product_to{place="C-DS", side="INPUT"}')
    assert call.args == {"place": "C-DS", "side": "input", "slide": False}
    assert str(call) == 'bring_product_to{place="C-DS", side="input", slide=false}'


def test_bring_product_to_slide_only_at_the_input() -> None:
    """bring_product_to: slide=true goes with side="input" only."""
    err = _argument_error('bring_product_to{place="C-RS1", side="output", slide=true}')
    assert (err.skill, err.argument) == ("bring_product_to", "slide")
    assert 'side="input"' in str(err)
    call = parse_and_validate('bring_product_to{place="C-RS1", side="output", slide=false}')
    assert call.args["slide"] is False


@pytest.mark.parametrize("literal", ['"true"', "1", "0"])
def test_bring_product_to_slide_must_be_a_boolean(literal: str) -> None:
    """bring_product_to: slide is a Lua boolean, not a string or number."""
    err = _argument_error(f'bring_product_to{{place="C-RS1", side="input", slide={literal}}}')
    assert err.argument == "slide"
    assert "true or false" in str(err)


def test_bring_product_to_side_values() -> None:
    """bring_product_to: side is input or output."""
    err = _argument_error('bring_product_to{place="C-RS1", side="slide"}')
    assert err.argument == "side"
    assert "input, output" in str(err)


# ax12gripper


@pytest.mark.parametrize(("given", "expected"), [("open", "OPEN"), ("Close", "CLOSE")])
def test_ax12gripper_command_upper_case(given: str, expected: str) -> None:
    """ax12gripper: command is OPEN or CLOSE, upper-cased."""
    assert parse_and_validate(f'ax12gripper{{command="{given}"}}').args == {"command": expected}


@pytest.mark.parametrize("literal", ['"GRAB"', "true", '"ınput"'])
def test_ax12gripper_command_rejected(literal: str) -> None:
    """ax12gripper: no command but OPEN and CLOSE."""
    err = _argument_error(f"ax12gripper{{command={literal}}}")
    assert (err.skill, err.argument) == ("ax12gripper", "command")
    assert "OPEN, CLOSE" in str(err)


def test_non_ascii_lookalikes_are_not_case_folded() -> None:
    """values are ASCII: "rıght" (dotless i) is not RIGHT even though it upper-cases so."""
    assert "rıght".upper() == "RIGHT"
    err = _argument_error('get_product_from{place="C-CS1", shelf="rıght"}')
    assert err.argument == "shelf"


# --- normalisation and SkillCall ---------------------------------------------


def test_validation_orders_arguments_as_the_seed_lists_them() -> None:
    """Normalised calls list arguments in §8 order, whatever order was given."""
    call = parse_and_validate('bring_product_to{slide=true, side="Input", place="C-RS2"}')
    assert str(call) == 'bring_product_to{place="C-RS2", side="input", slide=true}'
    assert list(call.args) == ["place", "side", "slide"]


def test_validation_returns_a_new_call() -> None:
    """validate_skill leaves the parsed call as it was."""
    parsed = parse_skill('ax12gripper{command="open"}')
    validated = validate_skill(parsed)
    assert parsed.args == {"command": "open"}
    assert validated.args == {"command": "OPEN"}
    assert validated is not parsed


def test_equality_tells_argument_types_apart() -> None:
    """arguments are typed: wait=1 differs from wait=1.0, slide=true from slide=1."""
    assert SkillCall("x", {"wait": 1}) != SkillCall("x", {"wait": 1.0})
    assert SkillCall("x", {"slide": True}) != SkillCall("x", {"slide": 1})
    assert SkillCall("x", {"a": 1, "b": "c"}) == SkillCall("x", {"b": "c", "a": 1})
    assert hash(SkillCall("x", {"a": 1, "b": "c"})) == hash(SkillCall("x", {"b": "c", "a": 1}))
    assert SkillCall("x", {}) != "x{}"


def test_skill_call_copies_its_arguments() -> None:
    """A call owns its arguments: changing the dict passed in does not change it."""
    args: dict[str, str | int | float | bool] = {"place": "C-BS"}
    call = SkillCall("ppgoto", args)
    args["place"] = "C-DS"
    assert call.args == {"place": "C-BS"}


@pytest.mark.parametrize(
    ("name", "args", "error"),
    [
        ("no space", {}, ValueError),
        ("", {}, ValueError),
        ("x", {"bad key": 1}, ValueError),
        ("x", {"a": None}, TypeError),
        ("x", {"a": [1]}, TypeError),
        ("x", {"a": float("inf")}, ValueError),
        ("x", {"a": float("nan")}, ValueError),
    ],
)
def test_skill_call_rejects_what_cannot_be_printed(
    name: str, args: dict[str, object], error: type[Exception]
) -> None:
    """A SkillCall is always printable as a string, so bad names/values fail early."""
    with pytest.raises(error):
        SkillCall(name, args)  # type: ignore[arg-type]
