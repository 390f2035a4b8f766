"""The shipped templates rendered and read as data (STYLE rule 9), and the
renderer's errors: StrictUndefined, syntax errors, unknown teams.

Issue: "every rendered object validates with kubernetes-validate --strict for
a pinned Kubernetes version, in the tests."
"""

from __future__ import annotations

import itertools
import json
import re
import shutil
from decimal import Decimal
from pathlib import Path
from typing import Any

import kubernetes_validate
import pytest
import typer

from sim_ctrl.cli.agent import agent as agent_command
from sim_ctrl.cli.rungame import run_game as run_game_command
from sim_ctrl.config import KUBERNETES_VERSION, REFBOX_PORT, default_templates_dir
from sim_ctrl.errors import TemplateError, UnknownTeamError
from sim_ctrl.jobs.model import JobParams, TemplateParameter
from sim_ctrl.jobs.render import TemplateRenderer, label_value
from sim_ctrl.refbox.settings import RefboxSettings

REFERENCE_TEAMS = ["greedy", "idle", "pddl", "pddl1"]
ROBOTS = {"pddl1": 1}
"""Robots of a reference team other than 3 (pddl1: a single-robot planner team)."""
AGENT_OF = {"pddl1": "pddl"}
"""The rcll-agent agent of a reference team whose name is not an agent's."""
ROBOT_POD_TEAMS = ["clips"]
"""Reference teams with robot pods instead of a central agent pod: not in PAIRINGS,
whose tests expect agent pods; tests/test_teams.py renders and plays them."""
PAIRINGS = list(itertools.product(REFERENCE_TEAMS, [*REFERENCE_TEAMS, "none"]))
NAMESPACE = "sim-t-000001-1"
SEED = 4242
CONTROL_KEY = "c0ffee" * 5 + "00"
KEY_FILE = "/run/secrets/sim-ctrl/crypto_key"
Obj = dict[str, Any]


def job_name_of(cyan: str, magenta: str) -> str:
    return f"T:000001:{cyan}-vs-{magenta}" if magenta != "none" else f"T:000001:{cyan}"


@pytest.fixture(scope="module")
def shipped() -> TemplateRenderer:
    return TemplateRenderer(default_templates_dir())


@pytest.fixture
def templates(tmp_path: Path) -> Path:
    """A copy of the shipped templates to add fragments to or break."""
    folder = tmp_path / "templates"
    shutil.copytree(default_templates_dir(), folder)
    return folder


def render(renderer: TemplateRenderer, cyan: str, magenta: str) -> tuple[JobParams, list[Obj]]:
    params = renderer.render_parameters("T", cyan, magenta)
    objects = renderer.render_game(
        params,
        namespace=NAMESPACE,
        job_name=job_name_of(cyan, magenta),
        game_seed=SEED,
        control_key=CONTROL_KEY,
    )
    return params, objects


def find(objects: list[Obj], kind: str, name: str) -> Obj:
    matches = [o for o in objects if o["kind"] == kind and o["metadata"]["name"] == name]
    assert len(matches) == 1, f"{kind}/{name}: {len(matches)} found"
    return matches[0]


def container(pod: Obj, name: str) -> Obj:
    matches = [c for c in pod["spec"]["containers"] if c["name"] == name]
    assert len(matches) == 1
    return matches[0]


def resolved_env(container_doc: Obj, objects: list[Obj]) -> dict[str, str]:
    """The container's environment with configMapKeyRefs and secretKeyRefs looked up."""
    env = {}
    for item in container_doc.get("env", []):
        if "value" in item:
            env[item["name"]] = item["value"]
        elif "secretKeyRef" in item["valueFrom"]:
            ref = item["valueFrom"]["secretKeyRef"]
            env[item["name"]] = find(objects, "Secret", ref["name"])["stringData"][ref["key"]]
        else:
            ref = item["valueFrom"]["configMapKeyRef"]
            env[item["name"]] = find(objects, "ConfigMap", ref["name"])["data"][ref["key"]]
    return env


def fragment_key(team: str) -> str:
    return f"key-{team}"


_UNITS = {"Ki": 2**10, "Mi": 2**20, "Gi": 2**30, "k": 10**3, "M": 10**6, "G": 10**9}


def quantity(text: str) -> Decimal:
    """A Kubernetes quantity: "500m" cores, "1.5Gi" bytes."""
    match = re.fullmatch(r"([0-9.]+)(m|Ki|Mi|Gi|k|M|G)?", str(text))
    assert match, text
    number, unit = Decimal(match.group(1)), match.group(2)
    if unit == "m":
        return number / 1000
    return number * _UNITS.get(unit or "", 1)


def parse_cli(command: Any, args: list[str]) -> dict[str, Any]:
    app = typer.Typer()
    app.command()(command)
    return typer.main.get_command(app).make_context("cmd", list(args)).params


# ---- every pairing renders and validates -------------------------------------------
@pytest.mark.parametrize(("cyan", "magenta"), PAIRINGS)
def test_every_rendered_object_validates_strictly(
    shipped: TemplateRenderer, cyan: str, magenta: str
) -> None:
    # issue: "every rendered object validates with kubernetes-validate --strict"
    _, objects = render(shipped, cyan, magenta)
    assert objects
    for obj in objects:
        kubernetes_validate.validate(obj, KUBERNETES_VERSION, strict=True)
        assert obj["metadata"]["namespace"] == NAMESPACE
        assert obj["metadata"]["labels"]["sim-ctrl/job"] == label_value(job_name_of(cyan, magenta))
        for c in obj.get("spec", {}).get("containers", []):
            assert set(c["resources"]) == {"requests", "limits"}
            assert set(c["resources"]["limits"]) == {"cpu", "memory"}


@pytest.mark.parametrize(("cyan", "magenta"), PAIRINGS)
def test_sim_pod_service_and_config(
    shipped: TemplateRenderer, cyan: str, magenta: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    params, objects = render(shipped, cyan, magenta)
    service = find(objects, "Service", "refbox")
    assert [p["port"] for p in service["spec"]["ports"]] == [REFBOX_PORT]
    sim = find(objects, "Pod", "rcll-sim")
    assert service["spec"]["selector"].items() <= sim["metadata"]["labels"].items()
    assert [c["name"] for c in sim["spec"]["containers"]] == ["refbox", "run-game"]
    assert sim["spec"]["restartPolicy"] == "Never"

    sim_entries = [p for p in params.template_parameters if p.template == "sim-refbox"]
    assert len(sim_entries) == 1
    assert sim_entries[0].sufficient_containers == ["run-game"]
    assert [p.sufficient_containers for p in params.template_parameters[1:]] == [
        [] for _ in params.template_parameters[1:]
    ]

    refbox = container(sim, "refbox")
    assert refbox["command"] == ["rcll-refbox"]
    assert refbox["ports"][0]["containerPort"] == REFBOX_PORT
    env = resolved_env(refbox, objects)
    single = magenta == "none"
    assert env["RCLL_REFBOX_TEAM_CYAN"] == cyan
    assert env["RCLL_REFBOX_KEY_CYAN"] == fragment_key(cyan)
    assert env["RCLL_REFBOX_ROBOTS_CYAN"] == str(ROBOTS.get(cyan, 3))
    assert env["RCLL_REFBOX_TEAM_MAGENTA"] == ("" if single else magenta)
    assert env["RCLL_REFBOX_KEY_MAGENTA"] == ("randomkey" if single else fragment_key(magenta))
    assert env["RCLL_REFBOX_ROBOTS_MAGENTA"] == ("0" if single else str(ROBOTS.get(magenta, 3)))
    assert env["RCLL_REFBOX_SEED"] == str(SEED)
    assert env["RCLL_REFBOX_START"] == "manual"
    assert env["RCLL_REFBOX_PORT"] == str(REFBOX_PORT)
    # The refbox reads exactly this environment (RCLL_REFBOX_<FIELD>).
    settings = RefboxSettings.merged(environ=env)
    assert (settings.team_cyan, settings.key_cyan, settings.robots_cyan) == (
        cyan,
        fragment_key(cyan),
        ROBOTS.get(cyan, 3),
    )
    assert settings.team_magenta == ("" if single else magenta)
    assert settings.robots_magenta == (0 if single else ROBOTS.get(magenta, 3))
    assert (settings.seed, settings.start, settings.time_mode) == (SEED, "manual", "lockstep")
    assert (settings.host, settings.port) == ("0.0.0.0", REFBOX_PORT)
    assert settings.control_key == CONTROL_KEY

    config = find(objects, "ConfigMap", "rcll-sim-config")
    assert config["data"]["team_cyan"] == cyan
    assert config["data"]["seed"] == str(SEED)
    # The keys are Secrets, one per team, not configuration.
    assert not any("key" in name for name in config["data"])
    assert find(objects, "Secret", "rcll-team-cyan")["stringData"] == {
        "crypto_key": fragment_key(cyan)
    }

    run_game = container(sim, "run-game")
    assert run_game["command"] == ["run-game"]
    # run-game reads its key from the environment the template gives it.
    run_game_env = resolved_env(run_game, objects)
    assert run_game_env["RCLL_REFBOX_CONTROL_KEY"] == CONTROL_KEY
    monkeypatch.setenv("RCLL_REFBOX_CONTROL_KEY", run_game_env["RCLL_REFBOX_CONTROL_KEY"])
    parsed = parse_cli(run_game_command, run_game["args"])
    assert (parsed["host"], parsed["port"]) == ("refbox", REFBOX_PORT)
    assert parsed["key"] == CONTROL_KEY


SECRET_REF = {"secretKeyRef": {"name": "rcll-sim-control", "key": "control_key"}}


@pytest.mark.parametrize(("cyan", "magenta"), PAIRINGS)
def test_only_the_sim_pod_gets_the_controller_key(
    shipped: TemplateRenderer, cyan: str, magenta: str
) -> None:
    # Without the key a team's agent could say hello as the controller and
    # start the game before the opponent connected.
    _, objects = render(shipped, cyan, magenta)
    secret = find(objects, "Secret", "rcll-sim-control")
    assert secret["type"] == "Opaque"
    assert secret["stringData"] == {"control_key": CONTROL_KEY}
    assert "data" not in secret
    sim = find(objects, "Pod", "rcll-sim")
    for name in ("refbox", "run-game"):
        env = {e["name"]: e for e in container(sim, name)["env"]}
        assert env["RCLL_REFBOX_CONTROL_KEY"]["valueFrom"] == SECRET_REF
    assert_no_team_pod_sees_the_key(objects)


def assert_no_team_pod_sees_the_key(objects: list[Obj]) -> None:
    team_pods = [o for o in objects if o["kind"] == "Pod" and o["metadata"]["name"] != "rcll-sim"]
    assert team_pods
    for pod in team_pods:
        assert pod["metadata"]["labels"]["sim-ctrl/component"] == "team"
        assert pod["spec"]["automountServiceAccountToken"] is False
        text = json.dumps(pod)
        for secret_word in ("rcll-sim-control", "control_key", "CONTROL_KEY", CONTROL_KEY):
            assert secret_word not in text, f"{pod['metadata']['name']} sees {secret_word}"
        # A team's pod names only its own team's Secret, and no key in the clear.
        own = pod["metadata"]["labels"]["sim-ctrl/team-color"]
        other = {"cyan": "magenta", "magenta": "cyan"}[own]
        assert f"rcll-team-{other}" not in text
        for secret in (o for o in objects if o["kind"] == "Secret"):
            for value in secret["stringData"].values():
                assert json.dumps(value) not in text, f"{pod['metadata']['name']} holds a key"
    # The sim pod is the only one that names the Secret at all.
    referring = [o["metadata"]["name"] for o in objects if "rcll-sim-control" in json.dumps(o)]
    assert referring == ["rcll-sim-control", "rcll-sim"]


def test_the_sim_pod_does_not_render_without_a_controller_key(shipped: TemplateRenderer) -> None:
    params = shipped.render_parameters("T", "greedy", "idle")
    (sim_entry,) = [p for p in params.template_parameters if p.template == "sim-refbox"]
    with pytest.raises(TemplateError, match=r"sim-refbox\.yaml\.j2:\d+: control_key is empty"):
        shipped.render_manifests(sim_entry, namespace=NAMESPACE, job_name="T:1:a", game_seed=1)
    # The creation-time check (no key given) renders with a dummy key.
    objects = shipped.render_game(params, namespace=NAMESPACE, job_name="T:1:a", game_seed=1)
    assert find(objects, "Secret", "rcll-sim-control")["stringData"]["control_key"] == "0" * 32


def test_vars_may_not_set_the_controller_key(templates: Path) -> None:
    game = templates / "game.yaml.j2"
    game.write_text(
        "metadata: {name: x}\n---\nparameters:\n- template: sim-refbox\n"
        "  vars: {control_key: mine}\n  sufficient_containers: [run-game]\n"
    )
    with pytest.raises(TemplateError, match="control_key are set by the controller"):
        TemplateRenderer(templates).render_parameters("T", "greedy", "none")


@pytest.mark.parametrize(("cyan", "magenta"), PAIRINGS)
def test_agent_pods_for_each_colour(
    shipped: TemplateRenderer, cyan: str, magenta: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    _, objects = render(shipped, cyan, magenta)
    teams = {"CYAN": cyan} if magenta == "none" else {"CYAN": cyan, "MAGENTA": magenta}
    pods = [o for o in objects if o["kind"] == "Pod" and o["metadata"]["name"] != "rcll-sim"]
    assert sorted(p["metadata"]["name"] for p in pods) == sorted(
        f"agent-{color.lower()}" for color in teams
    )
    for color, team in teams.items():
        pod = find(objects, "Pod", f"agent-{color.lower()}")
        assert pod["metadata"]["labels"]["sim-ctrl/team-color"] == color.lower()
        agent = container(pod, "agent")
        assert agent["command"] == ["rcll-agent"]
        agent_name = AGENT_OF.get(team, team)
        # The key is a file from the team's own Secret, never an argument.
        assert agent["args"] == [
            agent_name, "--team", team, "--color", color, "--key-file", KEY_FILE
        ]
        (volume,) = pod["spec"]["volumes"]
        assert volume["secret"]["secretName"] == f"rcll-team-{color.lower()}"
        assert agent["volumeMounts"][0]["mountPath"] + "/crypto_key" == KEY_FILE
        assert find(objects, "Secret", f"rcll-team-{color.lower()}")["stringData"] == {
            "crypto_key": f"key-{team}"
        }
        env = resolved_env(agent, objects)
        assert env == {"RCLL_REFBOX_HOST": "refbox", "RCLL_REFBOX_PORT": str(REFBOX_PORT)}
        # rcll-agent accepts these arguments and environment as they are.
        for name, value in env.items():
            monkeypatch.setenv(name, value)
        parsed = parse_cli(agent_command, agent["args"])
        assert (parsed["name"], parsed["team"], parsed["color"], str(parsed["key_file"])) == (
            agent_name,
            team,
            color,
            KEY_FILE,
        )
        assert (parsed["host"], parsed["port"]) == ("refbox", REFBOX_PORT)


def test_known_teams_are_the_fragments_without_none(shipped: TemplateRenderer) -> None:
    assert shipped.known_teams() == sorted([*REFERENCE_TEAMS, *ROBOT_POD_TEAMS])


def test_parameter_vars_are_the_three_seed_variables(shipped: TemplateRenderer) -> None:
    params = shipped.render_parameters("Cup", "greedy", "idle")
    assert params.parameter_vars == {
        "tournament_name": "Cup",
        "team_name_cyan": "greedy",
        "team_name_magenta": "idle",
    }
    assert "Cup" in params.parameter_doc_yaml


# ---- robot pods, defaults, the registry ---------------------------------------------
ROBOT_TEAM = """\
{% set num_robots = 2 %}
{% set robot_pod_image = "myteam/robot:1" %}
{% set crypto_key = "robokey" %}
{% set run_ros_pod = True %}
"""


def test_robot_pods_keep_the_seed_limits(templates: Path) -> None:
    (templates / "team-robots.j2").write_text(ROBOT_TEAM)
    renderer = TemplateRenderer(templates)
    params, objects = render(renderer, "robots", "greedy")
    robot_entries = [p for p in params.template_parameters if p.template == "robot-pod"]
    assert [p.vars["robot"] for p in robot_entries] == ["C-R1", "C-R2"]
    robots = [o for o in objects if o["metadata"]["labels"].get("app") == "robot"]
    assert sorted(p["metadata"]["name"] for p in robots) == ["robot-c1", "robot-c2"]
    for pod in robots:
        (robot,) = pod["spec"]["containers"]
        limits = robot["resources"]["limits"]
        # sim_ctrl/templates/README.md: at most a single core and 1.5 GB of memory per robot pod
        assert quantity(limits["cpu"]) <= 1
        assert quantity(limits["memory"]) <= Decimal("1.5") * 2**30
        assert robot["image"] == "myteam/robot:1"
        assert robot["command"][:2] == ["rcll-agent", "robots"]
        parsed = parse_cli(agent_command, robot["command"][1:])
        assert parsed["role"] == "robot"
        assert parsed["robot"] == pod["metadata"]["labels"]["sim-ctrl/robot"].upper()
        assert (parsed["team"], parsed["color"], str(parsed["key_file"])) == (
            "robots",
            "CYAN",
            KEY_FILE,
        )
        env = resolved_env(robot, objects)
        assert env["RCLL_ROBOT"] == parsed["robot"]
        assert env["RCLL_CRYPTO_KEY"] == "robokey"  # from the team's Secret
        assert env["RCLL_REFBOX_HOST"] == "refbox"
    # run_ros_pod is accepted and renders nothing; greedy's agent pod is there.
    assert {o["metadata"]["name"] for o in objects if o["kind"] == "Pod"} == {
        "rcll-sim",
        "robot-c1",
        "robot-c2",
        "agent-magenta",
    }
    env = resolved_env(container(find(objects, "Pod", "rcll-sim"), "refbox"), objects)
    assert env["RCLL_REFBOX_ROBOTS_CYAN"] == "2"
    assert_no_team_pod_sees_the_key(objects)  # robot pods neither


def test_robot_pod_command_from_the_fragment(templates: Path) -> None:
    (templates / "team-robots.j2").write_text(
        ROBOT_TEAM + '{% set robot_pod_command = ["my-robot", "--fast"] %}\n'
    )
    _, objects = render(TemplateRenderer(templates), "robots", "none")
    pod = find(objects, "Pod", "robot-c2")
    assert pod["spec"]["containers"][0]["command"] == ["my-robot", "--fast"]
    assert resolved_env(pod["spec"]["containers"][0], objects)["RCLL_ROBOT"] == "C-R2"


def test_crypto_key_defaults_to_randomkey(templates: Path) -> None:
    (templates / "team-plain.j2").write_text("{% set num_robots = 1 %}\n")
    _, objects = render(TemplateRenderer(templates), "plain", "idle")
    config = find(objects, "ConfigMap", "rcll-sim-config")
    assert find(objects, "Secret", "rcll-team-cyan")["stringData"]["crypto_key"] == "randomkey"
    assert config["data"]["robots_cyan"] == "1"
    # no pods() macro: no team pod for plain
    assert {o["metadata"]["name"] for o in objects if o["kind"] == "Pod"} == {
        "rcll-sim",
        "agent-magenta",
    }


def test_docker_registry_prefixes_every_image(templates: Path) -> None:
    game = templates / "game.yaml.j2"
    text = game.read_text()
    assert 'docker_registry | default("")' in text
    game.write_text(text.replace('default("")', 'default("registry.example:5000/")'))
    (templates / "team-robots.j2").write_text(ROBOT_TEAM)
    _, objects = render(TemplateRenderer(templates), "robots", "pddl")
    images = [c["image"] for o in objects if o["kind"] == "Pod" for c in o["spec"]["containers"]]
    assert len(images) == 5
    assert all(image.startswith("registry.example:5000/") for image in images)


def test_label_value_makes_job_names_label_safe() -> None:
    assert label_value("T:000001:A-vs-B") == "T.000001.A-vs-B"
    long_a = label_value("Tournament" * 10 + ":000001:a-vs-b")
    long_b = label_value("Tournament" * 10 + ":000002:a-vs-b")
    assert long_a != long_b
    for value in (long_a, long_b, label_value("x y/z:"), label_value("-a-")):
        assert len(value) <= 63
        assert re.fullmatch(r"(([A-Za-z0-9][-A-Za-z0-9_.]*)?[A-Za-z0-9])?", value)


# ---- errors that say what to fix ------------------------------------------------------
def test_unknown_team_lists_the_known_teams(shipped: TemplateRenderer) -> None:
    with pytest.raises(UnknownTeamError) as caught:
        shipped.render_parameters("T", "Carologistics", "idle")
    message = str(caught.value)
    assert "Carologistics" in message
    assert "clips, greedy, idle, pddl, pddl1" in message
    with pytest.raises(UnknownTeamError, match="known teams: clips, greedy, idle, pddl, pddl1"):
        shipped.render_parameters("T", "greedy", "nobody")


def test_none_is_no_cyan_team(shipped: TemplateRenderer) -> None:
    with pytest.raises(UnknownTeamError, match="single-team"):
        shipped.render_parameters("T", "none", "greedy")


def test_undefined_variable_names_file_line_and_variable(templates: Path) -> None:
    (templates / "team-broken.j2").write_text(
        "{% set num_robots = 3 %}\n"
        "{% macro pods(team_name, team_color) %}\n"
        "- template: agent-pod\n"
        "  vars: {image: {{ no_such_variable }}}\n"
        "{% endmacro %}\n"
    )
    with pytest.raises(TemplateError) as caught:
        TemplateRenderer(templates).render_parameters("T", "broken", "none")
    message = str(caught.value)
    assert "team-broken.j2:4" in message
    assert "no_such_variable" in message
    assert "game.yaml.j2" in message  # where it was called from


def test_undefined_variable_in_a_manifest_template(shipped: TemplateRenderer) -> None:
    param = TemplateParameter("agent-pod", {"pod_name": "agent-cyan"})
    with pytest.raises(TemplateError) as caught:
        shipped.render_manifests(param, namespace=NAMESPACE, job_name="T:1:a", game_seed=1)
    assert "agent-pod.yaml.j2" in str(caught.value)
    assert "undefined variable" in str(caught.value)


def test_syntax_error_names_file_and_line(templates: Path) -> None:
    (templates / "team-syntax.j2").write_text(
        "{% set num_robots = 3 %}\n\n{% if num_robots %}\nno endif\n"
    )
    with pytest.raises(TemplateError) as caught:
        TemplateRenderer(templates).render_parameters("T", "syntax", "none")
    assert re.search(r"team-syntax\.j2:\d+: template syntax error", str(caught.value))
    (templates / "game.yaml.j2").write_text("metadata:\n  name: {{ tournament_name }\n")
    with pytest.raises(TemplateError, match=r"game\.yaml\.j2:2: template syntax error"):
        TemplateRenderer(templates).render_parameters("T", "greedy", "none")


def test_fragment_without_num_robots_is_named(templates: Path) -> None:
    (templates / "team-empty.j2").write_text('{% set crypto_key = "k" %}\n')
    with pytest.raises(TemplateError, match=r"team-empty\.j2 must set num_robots"):
        TemplateRenderer(templates).render_parameters("T", "empty", "none")


def test_wrong_document_structure(templates: Path) -> None:
    game = templates / "game.yaml.j2"
    game.write_text("metadata:\n  name: {{ tournament_name }}\n")
    with pytest.raises(TemplateError, match="two YAML documents"):
        TemplateRenderer(templates).render_parameters("T", "greedy", "none")
    game.write_text("metadata: {name: x}\n---\nparameters:\n- template: sim-refbox\n  vars: [1]\n")
    with pytest.raises(TemplateError, match=r"parameters\[0\]\.vars must be a mapping"):
        TemplateRenderer(templates).render_parameters("T", "greedy", "none")
    game.write_text("metadata: {name: x}\n---\nparameters:\n- template: sim-refbox\n")
    with pytest.raises(TemplateError, match="sufficient_containers"):
        TemplateRenderer(templates).render_parameters("T", "greedy", "none")
    game.write_text("metadata: {name: x}\n---\nparameters: [a: [}\n")
    with pytest.raises(TemplateError, match="invalid YAML: line 3"):
        TemplateRenderer(templates).render_parameters("T", "greedy", "none")


def test_invalid_object_names_kind_name_and_field(shipped: TemplateRenderer) -> None:
    pod = {
        "apiVersion": "v1",
        "kind": "Pod",
        "metadata": {"name": "p", "namespace": NAMESPACE},
        "spec": {"containers": [{"name": "c", "image": "i", "comand": ["x"]}]},
    }
    with pytest.raises(TemplateError, match=r"Pod/p .*spec\.containers\.0.*comand"):
        shipped.validate([pod])
    with pytest.raises(kubernetes_validate.ValidationError):  # the same verdict
        kubernetes_validate.validate(pod, KUBERNETES_VERSION, strict=True)
    with pytest.raises(TemplateError, match="no kind Pod in apiVersion v9"):
        shipped.validate([{**pod, "apiVersion": "v9"}])
    bad_label = {
        "apiVersion": "v1",
        "kind": "ConfigMap",
        "metadata": {"name": "c", "namespace": NAMESPACE, "labels": {"job": "T:1:a"}},
    }
    with pytest.raises(TemplateError, match="ConfigMap/c: label job='T:1:a'"):
        shipped.validate([bad_label])


def test_sufficient_container_must_exist(shipped: TemplateRenderer) -> None:
    params = shipped.render_parameters("T", "greedy", "none")
    params.template_parameters[0].sufficient_containers = ["run-gaem"]
    with pytest.raises(TemplateError, match="sufficient container 'run-gaem'"):
        shipped.render_game(params, namespace=NAMESPACE, job_name="T:1:greedy", game_seed=1)


def test_a_validated_shape_does_not_let_other_values_through(shipped: TemplateRenderer) -> None:
    # Each shape is validated once (create-tournament renders many pairings that
    # differ only in names); what the schema checks (types, fields, enums) is part of it.
    def pod(name: str, policy: Any, port: Any) -> Obj:
        return {
            "apiVersion": "v1",
            "kind": "Pod",
            "metadata": {"name": name, "namespace": NAMESPACE},
            "spec": {
                "restartPolicy": policy,
                "containers": [{"name": "c", "image": "i", "ports": [{"containerPort": port}]}],
            },
        }

    shipped.validate([pod("a", "Never", 80)])
    shipped.validate([pod("b", "Never", 81)])  # other name, other number: still valid
    shipped.validate([pod("c", "Always", 80)])
    for bad in (pod("d", ["Never"], 80), pod("e", "Never", "80"), pod("f", True, 80)):
        with pytest.raises(kubernetes_validate.ValidationError):
            kubernetes_validate.validate(bad, KUBERNETES_VERSION, strict=True)
        with pytest.raises(TemplateError, match="not a valid Kubernetes"):
            shipped.validate([bad])
        with pytest.raises(TemplateError, match="not a valid Kubernetes"):
            shipped.validate([bad])  # and again: failures are not remembered as valid


def test_known_teams_see_a_new_fragment(templates: Path) -> None:
    renderer = TemplateRenderer(templates)
    assert "newteam" not in renderer.known_teams()
    shutil.copy(templates / "team-greedy.j2", templates / "team-newteam.j2")
    assert "newteam" in renderer.known_teams()
    (templates / "team-newteam.j2").unlink()
    assert "newteam" not in renderer.known_teams()
