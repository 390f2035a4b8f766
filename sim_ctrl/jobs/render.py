"""Rendering the templates: game.yaml.j2 into job parameters, and each
`<template>.yaml.j2` into Kubernetes objects (DESIGN "Contracts → Templates").

`TemplateRenderer.render_parameters` is what create-sim-job, create-tournament
and update-jobs call (through `sim_ctrl.jobs.tournament`), and
`TemplateRenderer.render_game` is how they check, before storing a job, that
all its manifests render and validate; the run-sim-jobs controller calls
`TemplateRenderer.render_manifests` per entry (`sim_ctrl.runner.job.render_game`)
to turn a job's parameters into the objects a backend launches. Rendering uses
Jinja2 with StrictUndefined (a missing variable is an error naming the
template and line, never an empty string); the output is parsed with
`yaml.safe_load_all` and from then on treated as data (STYLE rule 9).
Every failure is a `TemplateError` (or `UnknownTeamError`) saying what to fix.

Besides the Jinja2 built-ins, templates get:
- the filter `label_value`: a string made safe as a Kubernetes label value
  (job names contain ':', which label values may not): `T:000001:A-vs-B`
  becomes `T.000001.A-vs-B`; see `label_value`;
- the global `fail(message)`: stop rendering with a TemplateError (a
  fragment that sets no num_robots, say).

Manifest templates also get the run-time variables `namespace`, `job_name`,
`game_seed` and `control_key`: the refbox's controller key for this try of
the game (`secrets.token_hex(16)`, drawn by the controller per try; see
`sim_ctrl.runner.job.render_game`). Only the sim pod may see it: the
shipped sim-refbox.yaml.j2 puts it in the Secret `rcll-sim-control`, which
the refbox and run-game containers read. Creation-time checks render with
`CHECK_CONTROL_KEY`, a dummy.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import re
import time
import traceback
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

import yaml

from sim_ctrl.config import KUBERNETES_VERSION
from sim_ctrl.errors import TemplateError, UnknownTeamError
from sim_ctrl.jobs.model import JobParams, TemplateParameter

if TYPE_CHECKING:
    import jinja2

log = logging.getLogger(__name__)
# jinja2, jsonschema, kubernetes_validate and referencing are imported where
# templates are rendered and objects validated: together they cost about
# 0.25 CPU s to import, and `sim-ctrl play` imports this module (through the
# CLI) without rendering anything.

PARAMETER_TEMPLATE = "game.yaml.j2"
"""The parameter template create-sim-job renders unless told otherwise
(sim_ctrl/templates/README.md)."""
TEAM_PREFIX = "team-"
TEAM_SUFFIX = ".j2"
MANIFEST_SUFFIX = ".yaml.j2"
"""A parameter entry's `template: robot-pod` is the file robot-pod.yaml.j2."""
NO_TEAM = "none"
"""team-none.j2: the magenta side of a single-team game; never a cyan team."""
TEAM_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")
"""Team names are file names and parts of job names: no ':' or '/', no spaces."""

_LABEL_MAX = 63
_LABEL_VALUE = re.compile(r"(([A-Za-z0-9][-A-Za-z0-9_.]*)?[A-Za-z0-9])?")
_LABEL_NAME = re.compile(r"([A-Za-z0-9][-A-Za-z0-9_.]*)?[A-Za-z0-9]")
_DNS_LABEL = re.compile(r"[a-z0-9]([-a-z0-9]*[a-z0-9])?")
_DNS_1035_LABEL = re.compile(r"[a-z]([-a-z0-9]*[a-z0-9])?")
_DNS_SUBDOMAIN = re.compile(r"[a-z0-9]([-a-z0-9]*[a-z0-9])?(\.[a-z0-9]([-a-z0-9]*[a-z0-9])?)*")
_PARAMETER_KEYS = {"template", "vars", "sufficient_containers"}
_RUN_TIME_VARS = ("namespace", "job_name", "game_seed", "control_key")
CHECK_CONTROL_KEY = "0" * 32
"""The dummy controller key of creation-time checks (`render_game` without a
key): the shape of a real one (32 hex digits), never used by a refbox."""
_SafeLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
"""yaml.safe_load's loader, in C when PyYAML has libyaml (ten times faster:
a tournament parses thousands of documents)."""


def label_value(text: Any) -> str:
    """`text` as a valid Kubernetes label value (at most 63 characters of
    `[A-Za-z0-9._-]`, alphanumeric at both ends).

    ':' becomes '.', any other character that is not allowed becomes '_';
    a value longer than 63 characters keeps its first 54 and gets '-' and 8
    hex digits of its SHA-1, so distinct long job names stay distinct.
    The Jinja filter `label_value` is this function.
    """
    raw = str(text)
    value = re.sub(r"[^A-Za-z0-9._-]", "_", raw.replace(":", "."))
    value = value.strip("._-")
    if len(value) > _LABEL_MAX:
        digest = hashlib.sha1(raw.encode("utf-8")).hexdigest()[:8]
        value = value[:54].rstrip("._-") + "-" + digest
    return value


class _TemplateFail(Exception):
    """Raised by the templates' `fail()`; becomes a TemplateError with the location."""


def _fail(message: str) -> NoReturn:
    raise _TemplateFail(str(message))


class TemplateRenderer:
    """Renders the templates of one folder (game.yaml.j2, team-*.j2, *.yaml.j2).

    Args:
        templates_dir: the folder; the shipped one is `config.default_templates_dir()`.
        kubernetes_version: what `validate` checks objects against.

    Raises:
        TemplateError: the folder does not exist.
    """

    def __init__(self, templates_dir: Path, *, kubernetes_version: str = KUBERNETES_VERSION):
        self.templates_dir = Path(templates_dir).resolve()
        if not self.templates_dir.is_dir():
            raise TemplateError(f"no templates folder {self.templates_dir}")
        self.kubernetes_version = kubernetes_version
        # Jinja's default syntax settings (no trim_blocks), as rc11-sim-ctrl's
        # templates expect (sim_ctrl/templates/README.md: Jinja "in the default configuration").
        import jinja2

        self.env = jinja2.Environment(
            loader=jinja2.FileSystemLoader(str(self.templates_dir)),
            undefined=jinja2.StrictUndefined,
            extensions=["jinja2.ext.do"],
            keep_trailing_newline=True,
            autoescape=False,
        )
        self.env.filters["label_value"] = label_value
        self.env.globals["fail"] = _fail
        self._teams_listed: tuple[int, tuple[str, ...]] | None = None

    # ---- teams ---------------------------------------------------------------
    def known_teams(self) -> list[str]:
        """Team names with a fragment `team-<NAME>.j2`, sorted, without "none".

        The listing is kept while the folder's modification time stays the same
        (adding, removing or renaming a file changes it) and is over a second
        old (file times are as coarse as the kernel's clock tick):
        create-tournament asks twice per pairing.
        """
        try:
            stamp: int | None = self.templates_dir.stat().st_mtime_ns
        except OSError:
            stamp = None
        if stamp is not None and time.time_ns() - stamp < _LISTING_SETTLED_NS:
            stamp = None  # changed just now: a change within the same clock tick would not show
        if stamp is not None and self._teams_listed is not None and self._teams_listed[0] == stamp:
            return list(self._teams_listed[1])
        teams = []
        for path in self.templates_dir.glob(f"{TEAM_PREFIX}*{TEAM_SUFFIX}"):
            name = path.name[len(TEAM_PREFIX) : -len(TEAM_SUFFIX)]
            if name == NO_TEAM:
                continue
            if not TEAM_NAME.fullmatch(name):
                log.warning("ignoring %s: a team name is letters, digits, '_', '.', '+', '-'", path)
                continue
            teams.append(name)
        teams.sort()
        if stamp is not None:
            self._teams_listed = (stamp, tuple(teams))
        return teams

    def check_team(self, name: str, color: str, *, allow_none: bool = False) -> None:
        """Raise UnknownTeamError unless `name` has a fragment ("none" only if
        `allow_none`: the magenta side of a single-team game)."""
        if name == NO_TEAM:
            if (
                allow_none
                and (self.templates_dir / f"{TEAM_PREFIX}{NO_TEAM}{TEAM_SUFFIX}").is_file()
            ):
                return
            raise UnknownTeamError(
                f'"{NO_TEAM}" cannot play {color}: it stands for no team on the magenta side '
                f"of a single-team game; known teams: {self._known_list()}"
            )
        if name not in self.known_teams():
            raise UnknownTeamError(
                f"unknown team {name!r} ({color}): there is no {TEAM_PREFIX}{name}{TEAM_SUFFIX} "
                f"in {self.templates_dir}; known teams: {self._known_list()}"
            )

    def _known_list(self) -> str:
        return ", ".join(self.known_teams()) or "(none: add team-<NAME>.j2 files)"

    # ---- the parameter template ------------------------------------------------
    def render_parameters(
        self,
        tournament_name: str,
        team_cyan: str,
        team_magenta: str = NO_TEAM,
        *,
        template: str = PARAMETER_TEMPLATE,
    ) -> JobParams:
        """Render the parameter template for one pairing (README.md).

        Args:
            tournament_name, team_cyan, team_magenta: the only three variables
                the template gets; team_magenta "none" (or "") is a single-team game.
            template: the parameter template's file name in the folder.

        Returns:
            The input vars, the rendered document and its parameter entries.

        Raises:
            UnknownTeamError: a team has no fragment, or cyan is "none".
            TemplateError: the template is missing, broken, uses an undefined
                variable, renders invalid YAML or the wrong structure.
        """
        team_magenta = team_magenta or NO_TEAM
        self.check_team(team_cyan, "CYAN")
        self.check_team(team_magenta, "MAGENTA", allow_none=True)
        parameter_vars = {
            "tournament_name": tournament_name,
            "team_name_cyan": team_cyan,
            "team_name_magenta": team_magenta,
        }
        text = self._render(template, parameter_vars)
        docs = [doc for doc in self._load_yaml(template, text) if doc is not None]
        return JobParams(
            parameter_vars=parameter_vars,
            parameter_doc_yaml=text,
            template_parameters=_parameters_from_docs(template, docs),
        )

    # ---- manifest templates ----------------------------------------------------
    def render_manifests(
        self,
        param: TemplateParameter,
        *,
        namespace: str,
        job_name: str,
        game_seed: int,
        control_key: str = "",
    ) -> list[dict[str, Any]]:
        """Render `<param.template>.yaml.j2` with its vars plus namespace,
        job_name, game_seed and control_key (those win over vars of the same
        name; vars may not set them, see `_parameters_from_docs`).

        Args:
            control_key: the refbox's controller key for this try; the
                controller draws one per try, "" only in tests that do not care.

        Returns:
            The objects, one per non-empty YAML document.

        Raises:
            TemplateError: a missing or broken template, an undefined variable,
                invalid YAML, or a document that is not a mapping.
        """
        filename = param.template + MANIFEST_SUFFIX
        context = {
            **param.vars,
            "namespace": namespace,
            "job_name": job_name,
            "game_seed": game_seed,
            "control_key": control_key,
        }
        text = self._render(filename, context)
        objects = []
        for index, doc in enumerate(self._load_yaml(filename, text)):
            if not doc:
                continue
            if not isinstance(doc, dict):
                raise TemplateError(
                    f"{filename}: document {index + 1} is a {type(doc).__name__}, "
                    "not a Kubernetes object (a mapping)"
                )
            objects.append(doc)
        return objects

    def validate(self, objects: Iterable[Mapping[str, Any]], *, source: str = "") -> None:
        """Check objects against the Kubernetes schemas (kubernetes-validate,
        strict: no unknown fields) of the pinned version, and the name rules
        the schemas leave out (object names, label values).

        Raises:
            TemplateError: naming the object (kind/name), the field and the problem.
        """
        where = f"{source}: " if source else ""
        for obj in objects:
            kind = obj.get("kind", "?")
            name = (obj.get("metadata") or {}).get("name", "?")
            what = f"{where}{kind}/{name}"
            if not isinstance(obj.get("apiVersion"), str) or not isinstance(kind, str):
                raise TemplateError(f"{what}: every object needs apiVersion and kind")
            checker = _validator(self.kubernetes_version, kind, obj["apiVersion"], what)
            shape = (checker.key, _shape(obj, checker.vocabulary))
            if shape not in _VALID_SHAPES:
                import jsonschema.exceptions

                error = jsonschema.exceptions.best_match(checker.validator.iter_errors(dict(obj)))
                if error is not None:
                    path = ".".join(str(part) for part in error.path) or "(top level)"
                    raise TemplateError(
                        f"{what} is not a valid Kubernetes {checker.version} object: "
                        f"{path}: {error.message}"
                    )
                if len(_VALID_SHAPES) >= _VALID_SHAPES_MAX:
                    _VALID_SHAPES.clear()
                _VALID_SHAPES.add(shape)
            problem = _name_problem(obj)
            if problem:
                raise TemplateError(f"{what}: {problem}")

    def render_game(
        self,
        params: JobParams,
        *,
        namespace: str,
        job_name: str,
        game_seed: int,
        control_key: str = CHECK_CONTROL_KEY,
        validate: bool = True,
    ) -> list[dict[str, Any]]:
        """All objects of one game: every parameter entry rendered, validated,
        and checked together (unique kind/name, the namespace given, the
        sufficient containers present in the entry's pods).

        The creation-time check of create-sim-job, create-tournament and
        update-jobs; `control_key` defaults to the dummy `CHECK_CONTROL_KEY`.

        Raises:
            TemplateError: as for `render_manifests` and `validate`, or when
                the objects do not fit together.
        """
        objects: list[dict[str, Any]] = []
        seen: dict[tuple[str, str], str] = {}
        for param in params.template_parameters:
            source = param.template + MANIFEST_SUFFIX
            rendered = self.render_manifests(
                param,
                namespace=namespace,
                job_name=job_name,
                game_seed=game_seed,
                control_key=control_key,
            )
            if validate:
                self.validate(rendered, source=source)
            for obj in rendered:
                meta = obj.get("metadata") or {}
                key = (str(obj.get("kind")), str(meta.get("name")))
                if key in seen:
                    raise TemplateError(
                        f"{source}: {key[0]}/{key[1]} exists already (from {seen[key]}); "
                        "object names must be unique in a game"
                    )
                seen[key] = source
                if meta.get("namespace") != namespace:
                    raise TemplateError(
                        f"{source}: {key[0]}/{key[1]} must have metadata.namespace "
                        f"{{{{ namespace }}}} ({namespace!r}), not {meta.get('namespace')!r}"
                    )
            problem = _reference_agent_problem(rendered, params.parameter_vars)
            if problem:
                raise TemplateError(f"{source}: {problem}")
            containers = _pod_containers(rendered)
            for wanted in param.sufficient_containers:
                if wanted not in containers:
                    raise TemplateError(
                        f"{source}: sufficient container {wanted!r} is not a container of "
                        f"its pods ({', '.join(sorted(containers)) or 'none'})"
                    )
            objects += rendered
        return objects

    # ---- Jinja and YAML, with errors that say where ------------------------------
    def _render(self, name: str, context: Mapping[str, Any]) -> str:
        import jinja2  # imported by __init__ already: a dictionary lookup

        try:
            return self.env.get_template(name).render(dict(context))
        except jinja2.TemplateSyntaxError as error:
            raise TemplateError(_syntax_error_text(error, name)) from error
        except jinja2.TemplateNotFound as error:
            if error.name == name:
                raise TemplateError(f"no template {name} in {self.templates_dir}") from error
            raise TemplateError(
                f"{self._where(error, name)}: template {error.name} not found in "
                f"{self.templates_dir}"
            ) from error
        except jinja2.UndefinedError as error:
            raise TemplateError(
                f"{self._where(error, name)}: undefined variable: {error.message}"
            ) from error
        except _TemplateFail as error:
            raise TemplateError(f"{self._where(error, name)}: {error}") from error
        except Exception as error:  # template code can raise anything (a bad filter argument)
            raise TemplateError(
                f"{self._where(error, name)}: {type(error).__name__}: {error}"
            ) from error

    def _where(self, error: BaseException, name: str) -> str:
        """'file:line' of the innermost template frame, with the frames that led there."""
        frames = []
        for frame in traceback.extract_tb(error.__traceback__):
            try:
                inside = Path(frame.filename).resolve().is_relative_to(self.templates_dir)
            except (OSError, ValueError):
                inside = False
            if inside and frame.filename.endswith(".j2"):
                frames.append(f"{frame.filename}:{frame.lineno}")
        if not frames:
            return str(self.templates_dir / name)
        deduped = [f for i, f in enumerate(frames) if i == 0 or f != frames[i - 1]]
        innermost = deduped[-1]
        if len(deduped) > 1:
            return f"{innermost} (from {' → '.join(deduped[:-1])})"
        return innermost

    def _load_yaml(self, name: str, text: str) -> list[Any]:
        try:
            return _load_all(text)
        except yaml.YAMLError as error:
            mark = getattr(error, "problem_mark", None)
            if mark is not None:
                lines = text.splitlines()
                line = lines[mark.line] if mark.line < len(lines) else ""
                problem = getattr(error, "problem", None) or str(error)
                raise TemplateError(
                    f"{self.templates_dir / name} rendered invalid YAML: line {mark.line + 1} "
                    f"of the output ({line.strip()!r}): {problem}"
                ) from error
            raise TemplateError(
                f"{self.templates_dir / name} rendered invalid YAML: {error}"
            ) from error


_STR = "tag:yaml.org,2002:str"
_SEQ = "tag:yaml.org,2002:seq"
_MAP = "tag:yaml.org,2002:map"
_NOT_PLAIN = re.compile(r"[&*!]|<<")
"""Anchors, aliases, explicit tags and merge keys: text with any of these (or
these characters anywhere, in a string say) is loaded by PyYAML alone."""


def _load_all(text: str) -> list[Any]:
    """`yaml.load_all(text, Loader=_SafeLoader)`, the same objects, faster.

    PyYAML's C loader parses and composes in C but constructs each node in
    Python through generic machinery; rendered manifests are plain block YAML
    (no anchors, aliases, tags or merge keys), whose strings, lists and
    mappings are built here directly (other scalars, ints, booleans, nulls,
    floats, timestamps, by PyYAML's own constructor). create-tournament loads
    four documents per pairing. Anything unusual goes to PyYAML whole, so
    errors and special cases stay PyYAML's.
    """
    if _NOT_PLAIN.search(text) is None:
        loader = _SafeLoader(text)
        try:
            documents = []
            while loader.check_node():
                documents.append(_construct(loader, loader.get_node()))
            return documents
        except (TypeError, _NotPlain):
            pass  # an unhashable key, say: PyYAML says what is wrong
        finally:
            loader.dispose()
    return list(yaml.load_all(text, Loader=_SafeLoader))


class _NotPlain(Exception):
    """A node `_construct` leaves to PyYAML."""


def _construct(loader: Any, node: Any) -> Any:
    tag = node.tag
    if isinstance(node, yaml.ScalarNode):
        return node.value if tag == _STR else loader.construct_object(node, deep=True)
    if isinstance(node, yaml.SequenceNode) and tag == _SEQ:
        return [_construct(loader, item) for item in node.value]
    if isinstance(node, yaml.MappingNode) and tag == _MAP:
        mapping = {}
        for key_node, value_node in node.value:
            key = _construct(loader, key_node)
            mapping[key] = _construct(loader, value_node)  # TypeError if unhashable
        return mapping
    raise _NotPlain(tag)


def _minor(version: str) -> tuple[int, ...]:
    """(1, 37) of "1.37.0" or "v1.37"."""
    return tuple(int(part) for part in version.removeprefix("v").split(".")[:2])


@functools.cache
def _schema_version(desired: str) -> str:
    """The newest schema set of kubernetes-validate not newer than `desired`."""
    import kubernetes_validate
    import kubernetes_validate.utils

    wanted = _minor(desired)
    versions = [v for v in kubernetes_validate.utils.all_versions() if _minor(v) <= wanted]
    if not versions or wanted > _minor(kubernetes_validate.latest_version()):
        raise TemplateError(
            f"kubernetes-validate {kubernetes_validate.__version__} cannot check "
            f"Kubernetes {desired}"
        )
    return versions[-1]


@functools.cache
def _definitions(version: str) -> Any:
    import kubernetes_validate.utils

    return kubernetes_validate.utils.schema_contents(
        f"kubernetes-json-schema/v{version}-local-strict/_definitions.json", version
    )


@dataclass(frozen=True)
class _Checker:
    """The strict validator of one kind and what its schema compares strings with."""

    key: tuple[str, str, str]
    validator: Any
    version: str
    """major.minor, for messages."""
    vocabulary: frozenset[str] | None
    """Every string the schema names (enum, const); None when it also constrains
    strings otherwise (pattern, lengths): then every string counts."""


_VALIDATORS: dict[tuple[str, str, str], _Checker] = {}
_VALID_SHAPES: set[tuple[Any, ...]] = set()
"""Shapes (see `_shape`) of objects that validated: the same shape is valid again."""
_VALID_SHAPES_MAX = 100_000
_LISTING_SETTLED_NS = 1_000_000_000
_TEXT = object()
"""A string the schema does not look at beyond its type."""
_STRING_KEYWORDS = frozenset({"pattern", "minLength", "maxLength"})
"""What jsonschema checks of a string besides its type and enum (it asserts no
`format` unless given a format checker)."""
_SCHEMA_MAPS = frozenset({"properties", "patternProperties", "$defs", "definitions"})


def _shape(value: Any, vocabulary: frozenset[str] | None) -> Any:
    """What validating `value` against a schema with this vocabulary depends on:
    the structure, key names, types, numbers, and only those strings the schema
    names (enum/const values); any other string is just a string to it. So two
    objects of one shape are both valid or both not, and each shape of a
    tournament's manifests is validated once (create-tournament renders every
    pairing, which differ only in names)."""
    if isinstance(value, str):
        return value if vocabulary is None or value in vocabulary else _TEXT
    if isinstance(value, dict):
        return ("{", tuple((key, _shape(item, vocabulary)) for key, item in value.items()))
    if isinstance(value, list):
        return ("[", tuple(_shape(item, vocabulary) for item in value))
    return (type(value).__name__, value)  # 1, 1.0 and True hash alike but differ in type


def _schema_strings(schema: Any, found: set[str]) -> bool:
    """Add the enum/const strings of `schema` to `found`; False if it also
    constrains strings by pattern, length or an asserted format."""
    if isinstance(schema, list):
        return all([_schema_strings(item, found) for item in schema])
    if not isinstance(schema, dict):
        return True
    plain = True
    for keyword, value in schema.items():
        if keyword in _SCHEMA_MAPS and isinstance(value, dict):
            plain = all([_schema_strings(item, found) for item in value.values()]) and plain
        elif keyword == "enum" and isinstance(value, list):
            found.update(item for item in value if isinstance(item, str))
        elif keyword == "const":
            if isinstance(value, str):
                found.add(value)
        elif keyword in _STRING_KEYWORDS:
            plain = False
        elif isinstance(value, dict | list):
            plain = _schema_strings(value, found) and plain
    return plain


@functools.cache
def _definitions_vocabulary(version: str) -> frozenset[str] | None:
    found: set[str] = set()
    return frozenset(found) if _schema_strings(_definitions(version), found) else None


def _validator(desired: str, kind: str, api_version: str, what: str) -> _Checker:
    """A strict validator for one kind, as `kubernetes_validate.validate(...,
    strict=True)` builds it, but built once: that function reads the schema
    files (megabytes of JSON) on every call, far too slow for a tournament of
    hundreds of games."""
    import jsonschema.validators
    import kubernetes_validate.utils
    from referencing import Registry, Resource

    version = _schema_version(desired)
    key = (version, kind, api_version)
    if key not in _VALIDATORS:
        # rbac.authorization.k8s.io/v1 -> rbac-v1, as kubernetes-validate names its files
        group_version = re.sub(r"^([^./]*)(?:\.[^/]*)?/", r"\1-", api_version)
        filename = (
            f"kubernetes-json-schema/v{version}-local-strict/{kind.lower()}-{group_version}.json"
        )
        try:
            schema = kubernetes_validate.utils.schema_contents(filename, version)
        except FileNotFoundError as error:
            raise TemplateError(
                f"{what}: Kubernetes {version} has no kind {kind} in apiVersion {api_version}"
            ) from error
        registry: Registry = Resource.from_contents(schema) @ Registry()
        registry = Resource.from_contents(_definitions(version)) @ registry
        found: set[str] = set()
        definitions = _definitions_vocabulary(version)
        plain = _schema_strings(schema, found)
        vocabulary = None if not plain or definitions is None else frozenset(found | definitions)
        _VALIDATORS[key] = _Checker(
            key=key,
            validator=jsonschema.validators.Draft202012Validator(schema, registry=registry),
            version=kubernetes_validate.utils.major_minor(version),
            vocabulary=vocabulary,
        )
    return _VALIDATORS[key]


def _parameters_from_docs(name: str, docs: list[Any]) -> list[TemplateParameter]:
    """Check the parameter document's structure (sim_ctrl/templates/README.md); read its entries."""
    if len(docs) != 2:
        raise TemplateError(
            f"{name} must render two YAML documents (metadata, then parameters), not {len(docs)}"
        )
    meta, body = docs
    if not isinstance(meta, dict) or not isinstance(meta.get("metadata"), dict):
        raise TemplateError(f"{name}: the first document needs a mapping `metadata`")
    if not isinstance(meta["metadata"].get("name"), str) or not meta["metadata"]["name"]:
        raise TemplateError(f"{name}: the first document needs metadata.name (the tournament)")
    if not isinstance(body, dict) or not isinstance(body.get("parameters"), list):
        raise TemplateError(f"{name}: the second document needs a list `parameters`")
    parameters = []
    for index, entry in enumerate(body["parameters"]):
        where = f"{name}: parameters[{index}]"
        if not isinstance(entry, dict):
            raise TemplateError(f"{where} must be a mapping, not {type(entry).__name__}")
        unknown = sorted(set(map(str, entry)) - _PARAMETER_KEYS)
        if unknown:
            raise TemplateError(
                f"{where}: unknown key(s) {', '.join(unknown)} "
                f"(allowed: {', '.join(sorted(_PARAMETER_KEYS))})"
            )
        template = entry.get("template")
        if not isinstance(template, str) or not template:
            raise TemplateError(f"{where}.template must be a template name (a string)")
        variables = entry.get("vars", {})
        if variables is None:
            variables = {}
        if not isinstance(variables, dict):
            raise TemplateError(f"{where}.vars must be a mapping, not {type(variables).__name__}")
        sufficient = entry.get("sufficient_containers", [])
        if sufficient is None:
            sufficient = []
        if not isinstance(sufficient, list) or not all(isinstance(c, str) for c in sufficient):
            raise TemplateError(f"{where}.sufficient_containers must be a list of container names")
        clash = sorted(set(variables) & set(_RUN_TIME_VARS))
        if clash:
            raise TemplateError(
                f"{where}.vars: {', '.join(clash)} are set by the controller at run time"
            )
        parameters.append(TemplateParameter(template, dict(variables), list(sufficient)))
    if not any(p.sufficient_containers for p in parameters):
        raise TemplateError(
            f"{name}: no parameter entry names sufficient_containers, so nothing would "
            "tell when the game is over (rc11-sim-ctrl's sim-refbox entry has [run-game])"
        )
    return parameters


def _pod_containers(objects: Iterable[Mapping[str, Any]]) -> set[str]:
    """Container names of the pods, as bare names and as pod/container."""
    names: set[str] = set()
    for obj in objects:
        if obj.get("kind") != "Pod":
            continue
        pod = (obj.get("metadata") or {}).get("name", "")
        for container in (obj.get("spec") or {}).get("containers") or []:
            names |= {container.get("name", ""), f"{pod}/{container.get('name', '')}"}
    return names


_TAG_EDGE = re.compile(r"\{[%{#]|[%}#]\}")


def _syntax_error_text(error: jinja2.TemplateSyntaxError, name: str) -> str:
    """A Jinja syntax error that points at the mistake: Jinja reports the line
    where it noticed it, which after an unclosed tag (`{% set x = 1` without
    `%}`) is a later one; then the tag's own line comes first, with both lines."""
    filename = error.filename or error.name or name
    lines = (error.source or "").splitlines()
    noticed = error.lineno
    text = f"template syntax error: {error.message}"
    opener: re.Match[str] | None = None
    for edge in _TAG_EDGE.finditer("\n".join(lines[:noticed])):
        if not edge.group().startswith("{"):
            opener = None
        elif opener is None:
            opener = edge
        else:
            break  # a tag opened inside an open tag: the first one was never closed
    if opener is not None and lines:
        opened = error.source.count("\n", 0, opener.start()) + 1 if error.source else noticed
        if opened < noticed:
            return (
                f"{filename}:{opened}: template syntax error: the tag {opener.group()} opened "
                f"here ({lines[opened - 1].strip()!r}) is not closed; Jinja noticed it at "
                f"line {noticed}: {error.message}"
            )
    if 0 < noticed <= len(lines) and lines[noticed - 1].strip():
        text += f" (line {noticed}: {lines[noticed - 1].strip()!r})"
    return f"{filename}:{noticed}: {text}"


REFERENCE_IMAGE_MARK = "sim-ctrl/"
"""Images whose name contains this are the project's own: their `rcll-agent`
knows exactly the reference agents (`sim_ctrl.agents.AGENTS`)."""


def _reference_agent_problem(
    objects: Iterable[Mapping[str, Any]], parameter_vars: Mapping[str, Any]
) -> str:
    """A container of a reference image that runs `rcll-agent NAME` with a NAME
    the image does not have (a typo such as `agent: greedyy` in a team
    fragment, which would otherwise leave the team MISSING in every game); "" if none."""
    from sim_ctrl.agents import AGENTS  # the registry only: no agent is imported

    for obj in objects:
        if obj.get("kind") != "Pod":
            continue
        meta = obj.get("metadata") or {}
        colour = str((meta.get("labels") or {}).get("sim-ctrl/team-color", ""))
        team = parameter_vars.get(f"team_name_{colour}", "")
        for container in (obj.get("spec") or {}).get("containers") or []:
            if REFERENCE_IMAGE_MARK not in str(container.get("image", "")):
                continue
            words = [
                str(w) for w in [*(container.get("command") or []), *(container.get("args") or [])]
            ]
            if len(words) < 2 or Path(words[0]).name != "rcll-agent" or words[1] in AGENTS:
                continue
            fragment = f" (set in {TEAM_PREFIX}{team}{TEAM_SUFFIX})" if team else ""
            return (
                f"Pod/{meta.get('name', '?')} runs rcll-agent {words[1]!r}{fragment}, which the "
                f"reference image does not have; choose one of: {', '.join(sorted(AGENTS))}"
            )
    return ""


def _name_problem(obj: Mapping[str, Any]) -> str:
    """What the API server would reject about names and labels, which the
    JSON schemas do not check; "" if nothing."""
    meta = obj.get("metadata") or {}
    name = meta.get("name")
    if not isinstance(name, str) or not name:
        return "metadata.name is missing"
    if obj.get("kind") == "Service":
        if len(name) > _LABEL_MAX or not _DNS_1035_LABEL.fullmatch(name):
            return f"Service name {name!r} must be a DNS-1035 label (a-z, 0-9, '-', ≤63)"
    elif len(name) > 253 or not _DNS_SUBDOMAIN.fullmatch(name):
        return f"metadata.name {name!r} must be a DNS-1123 subdomain (a-z, 0-9, '-', '.')"
    namespace = meta.get("namespace")
    if namespace is not None and (
        len(str(namespace)) > _LABEL_MAX or not _DNS_LABEL.fullmatch(str(namespace))
    ):
        return f"metadata.namespace {namespace!r} must be a DNS-1123 label"
    for key, value in (meta.get("labels") or {}).items():
        prefix, _, label = str(key).rpartition("/")
        if (
            len(label) > _LABEL_MAX
            or not _LABEL_NAME.fullmatch(label)
            or (prefix and (len(prefix) > 253 or not _DNS_SUBDOMAIN.fullmatch(prefix)))
        ):
            return f"label key {key!r} is not a valid Kubernetes label key"
        if len(str(value)) > _LABEL_MAX or not _LABEL_VALUE.fullmatch(str(value)):
            return (
                f"label {key}={value!r} is not a valid label value (≤63 of A-Z a-z 0-9 . _ -, "
                "alphanumeric at both ends; use the label_value filter)"
            )
    for container in (obj.get("spec") or {}).get("containers") or []:
        cname = str(container.get("name", ""))
        if len(cname) > _LABEL_MAX or not _DNS_LABEL.fullmatch(cname):
            return f"container name {cname!r} must be a DNS-1123 label"
    return ""
