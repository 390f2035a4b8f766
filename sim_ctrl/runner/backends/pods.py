"""The reading of a game's rendered objects into pod plans, shared by the backends.

Written once (DESIGN "Backends", STYLE rule 12) for the local and Docker
backends and the fake kubelet of the Kubernetes tests: `plan_game` turns the
Pods, Services, ConfigMaps and Secrets of one game into `PodPlan`s, each with
its `ContainerPlan`s: image, command and args with Kubernetes `$(VAR)`
expansion, env (plain values, ConfigMap and Secret references, `envFrom`,
`fieldRef`s), working dir, ports, CPU and memory limits, and the files of
Secret and ConfigMap volumes with their mount paths. Which pod is a team's
comes from its labels (`sim-ctrl/component: team`, `sim-ctrl/team-color`),
which Service names a pod answers to from the Services' selectors.

Everything here is pure: no process, container or socket is touched. Each
backend then only decides how to start, watch and stop (and, for the local
backend, how to map Service names and mount paths onto one machine).
"""

from __future__ import annotations

import base64
import logging
import re
import socket
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

from sim_ctrl.errors import PermanentError
from sim_ctrl.runner.backends.base import GameContext, Manifest

log = logging.getLogger(__name__)

COMPONENT_LABEL = "sim-ctrl/component"
"""Pod label: `sim` for the simulation base pod, `team` for a team's pods."""
TEAM_COLOR_LABEL = "sim-ctrl/team-color"
"""Pod label of team pods: `cyan` or `magenta`."""
DEFAULT_FILE_MODE = 0o644
"""Mode of Secret and ConfigMap volume files without `defaultMode` (as Kubernetes)."""

_VAR_REF = re.compile(r"\$\$|\$\(([A-Za-z_][A-Za-z0-9_.-]*)\)")
_CPU = re.compile(r"^([0-9]+(?:\.[0-9]+)?)(m?)$")
_MEMORY = re.compile(r"^([0-9]+(?:\.[0-9]+)?)([EPTGMK]i?|[kmu]?)$")
_MEMORY_UNITS = {
    "": 1,
    "k": 10**3,
    "K": 10**3,
    "M": 10**6,
    "G": 10**9,
    "T": 10**12,
    "P": 10**15,
    "E": 10**18,
    "Ki": 2**10,
    "Mi": 2**20,
    "Gi": 2**30,
    "Ti": 2**40,
    "Pi": 2**50,
    "Ei": 2**60,
}


@dataclass(frozen=True)
class MountedFile:
    """One file of a Secret or ConfigMap volume, at its path inside the container."""

    path: str
    content: bytes
    mode: int
    secret: bool
    """From a Secret (backends write these with care: 0600, one copy per container)."""


@dataclass(frozen=True)
class ContainerPlan:
    """One container as the manifest describes it, every reference resolved."""

    pod: str
    name: str
    image: str
    command: list[str]
    """The entrypoint override, `$(VAR)`-expanded; empty: the image's entrypoint."""
    args: list[str]
    """`$(VAR)`-expanded; with an empty command they replace the image's CMD."""
    env: dict[str, str]
    """Only what the manifest defines (no inherited variables)."""
    secret_env: frozenset[str]
    """The names in `env` whose values came from a Secret."""
    working_dir: str
    ports: list[int]
    """Declared TCP container ports."""
    cpu_limit: float | None
    """Cores (`limits.cpu`), None when unlimited."""
    memory_limit: int | None
    """Bytes (`limits.memory`), None when unlimited."""
    files: list[MountedFile] = field(default_factory=list)
    scratch_dirs: list[str] = field(default_factory=list)
    """Mount paths of `emptyDir` volumes (writable, empty at start)."""

    @property
    def key(self) -> str:
        return f"{self.pod}/{self.name}"

    @property
    def argv(self) -> list[str]:
        """command + args (what runs when the command is set)."""
        return [*self.command, *self.args]


@dataclass(frozen=True)
class PodPlan:
    name: str
    labels: dict[str, str]
    hostname: str
    containers: list[ContainerPlan]

    @property
    def component(self) -> str:
        return self.labels.get(COMPONENT_LABEL, "")

    @property
    def is_team(self) -> bool:
        """A team's pod: untrusted code, isolated from the other team and the game's secrets."""
        return self.component == "team"

    @property
    def team_color(self) -> str:
        return self.labels.get(TEAM_COLOR_LABEL, "")


@dataclass(frozen=True)
class ServicePlan:
    name: str
    selector: dict[str, str]
    ports: list[tuple[int, int]]
    """(port, targetPort) pairs."""

    def selects(self, pod: PodPlan) -> bool:
        return bool(self.selector) and all(
            pod.labels.get(key) == value for key, value in self.selector.items()
        )

    def hostnames(self, namespace: str) -> list[str]:
        """Every DNS name the Service answers to, as Kubernetes resolves them."""
        return [
            self.name,
            f"{self.name}.{namespace}",
            f"{self.name}.{namespace}.svc",
            f"{self.name}.{namespace}.svc.cluster.local",
        ]


@dataclass(frozen=True)
class GamePlan:
    namespace: str
    pods: list[PodPlan]
    services: list[ServicePlan]

    @property
    def containers(self) -> list[ContainerPlan]:
        return [c for pod in self.pods for c in pod.containers]

    def aliases(self, pod: PodPlan) -> list[str]:
        """The DNS names of every Service whose selector matches the pod."""
        return [
            name
            for service in self.services
            if service.selects(pod)
            for name in service.hostnames(self.namespace)
        ]

    def hostnames(self) -> set[str]:
        return {name for s in self.services for name in s.hostnames(self.namespace)}


PodIp = Callable[[str], str]
"""The IP a pod gets (by pod name), for `fieldRef: status.podIP`."""


def plan_game(
    objects: list[Manifest], context: GameContext, *, pod_ip: PodIp | None = None
) -> GamePlan:
    """Read the game's objects into pod plans, in manifest order.

    Args:
        objects: the game's Kubernetes objects; kinds other than Pod, Service,
            ConfigMap and Secret are ignored (logged).
        context: the game's job name and namespace.
        pod_ip: the IP for `status.podIP` / `status.hostIP` fieldRefs
            (default: 127.0.0.1).

    Raises:
        PermanentError: a missing ConfigMap, Secret or key, an unsupported
            feature (initContainers, a volume kind other than secret,
            configMap and emptyDir), a bad resource quantity, no containers.
    """
    config_maps: dict[str, dict[str, str]] = {}
    secrets: dict[str, dict[str, str]] = {}
    services: list[ServicePlan] = []
    pods: list[Manifest] = []
    for obj in objects:
        kind = obj.get("kind")
        if kind == "ConfigMap":
            config_maps[name_of(obj)] = {str(k): str(v) for k, v in (obj.get("data") or {}).items()}
        elif kind == "Secret":
            secrets[name_of(obj)] = secret_data(obj)
        elif kind == "Service":
            services.append(_plan_service(obj))
        elif kind == "Pod":
            pods.append(obj)
        else:
            log.debug("%s: ignoring a %s object", context.namespace, kind)
    ip_of = pod_ip or (lambda _pod: "127.0.0.1")
    maps = {"ConfigMap": config_maps, "Secret": secrets}
    planned = [_plan_pod(pod, context, ip_of, maps) for pod in pods]
    if not any(pod.containers for pod in planned):
        raise PermanentError(f"game {context.job_name}: the manifests define no containers")
    return GamePlan(context.namespace, planned, services)


Started = TypeVar("Started")
"""A backend's record of one started container (a process, a Docker container)."""


def match_sufficient(
    started: list[Started], names: list[str], key_of: Callable[[Started], tuple[str, str]]
) -> list[Started]:
    """The started containers that `sufficient_containers` names (all of them when empty).

    Args:
        started: the backend's records of a game's containers.
        names: `sufficient_containers`; each a container name or "pod/container".
        key_of: (the record's "pod/container" key, its container name).

    Raises:
        PermanentError: a name matches no container of the game.
    """
    if not names:
        return list(started)
    targets: list[Started] = []
    for name in names:
        matches = [item for item in started if name in key_of(item)]
        if not matches:
            known = ", ".join(key_of(item)[0] for item in started)
            raise PermanentError(
                f"sufficient container {name!r} is not in the game (containers: {known}): "
                "fix sufficient_containers in the game template"
            )
        targets.extend(matches)
    return targets


def image_repository(image: str) -> str:
    """The image name without registry, tag and digest.

    `localhost:5000/sim-ctrl/agent:v1` -> `sim-ctrl/agent`. The last two path
    components are the repository, whatever registry (or organization)
    prefixes them.
    """
    name = image.split("@", 1)[0]
    head, _, last = name.rpartition("/")
    last = last.split(":", 1)[0]
    parts = [*(head.split("/") if head else []), last]
    return "/".join(parts[-2:])


def cpu_cores(quantity: object, where: str) -> float:
    """A Kubernetes CPU quantity ("1", "500m", 0.5) in cores.

    Raises:
        PermanentError: not a CPU quantity.
    """
    match = _CPU.match(str(quantity).strip())
    if not match:
        raise PermanentError(f"{where}: {quantity!r} is not a CPU quantity (e.g. 1 or 500m)")
    value = float(match.group(1))
    return value / 1000 if match.group(2) else value


def memory_bytes(quantity: object, where: str) -> int:
    """A Kubernetes memory quantity ("1536Mi", "1Gi", "512M", 1048576) in bytes.

    Raises:
        PermanentError: not a memory quantity.
    """
    match = _MEMORY.match(str(quantity).strip())
    if not match or match.group(2) in ("m", "u"):
        raise PermanentError(f"{where}: {quantity!r} is not a memory quantity (e.g. 1536Mi)")
    return int(float(match.group(1)) * _MEMORY_UNITS[match.group(2)])


def secret_data(secret: Manifest) -> dict[str, str]:
    """A Secret's `data` (base64) and `stringData`, decoded."""
    data = {
        str(k): base64.b64decode(str(v)).decode("utf-8", "replace")
        for k, v in (secret.get("data") or {}).items()
    }
    data.update({str(k): str(v) for k, v in (secret.get("stringData") or {}).items()})
    return data


def name_of(obj: Manifest) -> str:
    name = (obj.get("metadata") or {}).get("name")
    if not name:
        raise PermanentError(f"a {obj.get('kind')} object has no metadata.name: fix the template")
    return str(name)


def expand(value: str, env: dict[str, str]) -> str:
    """Kubernetes `$(VAR)` expansion: defined variables are substituted, `$$` is `$`,
    unknown references stay as they are."""

    def substitute(match: re.Match[str]) -> str:
        if match.group(0) == "$$":
            return "$"
        return env.get(match.group(1), match.group(0))

    return _VAR_REF.sub(substitute, value)


# ---- the pieces --------------------------------------------------------------------
Maps = dict[str, dict[str, dict[str, str]]]


def _plan_service(service: Manifest) -> ServicePlan:
    spec = service.get("spec") or {}
    ports = []
    for entry in spec.get("ports") or []:
        port = int(entry["port"])
        target = entry.get("targetPort", port)
        ports.append((port, int(target) if str(target).isdigit() else port))
    selector = {str(k): str(v) for k, v in (spec.get("selector") or {}).items()}
    return ServicePlan(name_of(service), selector, ports)


def _plan_pod(pod: Manifest, context: GameContext, ip_of: PodIp, maps: Maps) -> PodPlan:
    pod_name = name_of(pod)
    spec = pod.get("spec") or {}
    labels = {str(k): str(v) for k, v in ((pod.get("metadata") or {}).get("labels") or {}).items()}
    if spec.get("initContainers"):
        raise PermanentError(
            f"pod {pod_name} has initContainers, which sim_ctrl's backends do not run: "
            "start them from the main container's command"
        )
    volumes = {str(v.get("name")): v for v in spec.get("volumes") or []}
    containers = [
        _plan_container(pod_name, container, context, ip_of, maps, volumes)
        for container in spec.get("containers") or []
    ]
    return PodPlan(pod_name, labels, str(spec.get("hostname") or pod_name), containers)


def _plan_container(
    pod: str,
    container: Manifest,
    context: GameContext,
    ip_of: PodIp,
    maps: Maps,
    volumes: dict[str, Manifest],
) -> ContainerPlan:
    name = str(container.get("name") or "")
    where = f"container {name} of pod {pod}"
    env: dict[str, str] = {}
    from_secret: set[str] = set()
    for source in container.get("envFrom") or []:
        prefix = str(source.get("prefix") or "")
        if "configMapRef" in source:
            data = _lookup(maps["ConfigMap"], "ConfigMap", source["configMapRef"], where)
        elif "secretRef" in source:
            data = _lookup(maps["Secret"], "Secret", source["secretRef"], where)
            from_secret.update(prefix + key for key in data or {})
        else:
            raise PermanentError(f"{where}: unsupported envFrom entry {source}")
        env.update({prefix + key: value for key, value in (data or {}).items()})
    for var in container.get("env") or []:
        var_name = str(var["name"])
        if "valueFrom" in var:
            source = var["valueFrom"]
            resolved = _value_from(source, var_name, where, context, pod, ip_of, maps)
            if resolved is None:
                continue
            env[var_name] = resolved
            if "secretKeyRef" in source:
                from_secret.add(var_name)
            else:
                from_secret.discard(var_name)
        else:
            env[var_name] = expand(str(var.get("value", "")), env)
            from_secret.discard(var_name)
    cpu, memory = _limits(container, where)
    files, scratch = _mounts(container, volumes, maps, where)
    return ContainerPlan(
        pod=pod,
        name=name,
        image=str(container.get("image") or ""),
        command=[expand(str(part), env) for part in container.get("command") or []],
        args=[expand(str(part), env) for part in container.get("args") or []],
        env=env,
        secret_env=frozenset(from_secret),
        working_dir=str(container.get("workingDir") or ""),
        ports=sorted(
            {
                int(p["containerPort"])
                for p in container.get("ports") or []
                if p.get("containerPort") and p.get("protocol", "TCP") == "TCP"
            }
        ),
        cpu_limit=cpu,
        memory_limit=memory,
        files=files,
        scratch_dirs=scratch,
    )


def _limits(container: Manifest, where: str) -> tuple[float | None, int | None]:
    limits = (container.get("resources") or {}).get("limits") or {}
    cpu = cpu_cores(limits["cpu"], where) if "cpu" in limits else None
    memory = memory_bytes(limits["memory"], where) if "memory" in limits else None
    return cpu, memory


def _mounts(
    container: Manifest, volumes: dict[str, Manifest], maps: Maps, where: str
) -> tuple[list[MountedFile], list[str]]:
    files: list[MountedFile] = []
    scratch: list[str] = []
    for mount in container.get("volumeMounts") or []:
        volume_name = str(mount.get("name"))
        mount_path = str(mount.get("mountPath") or "")
        if not mount_path.startswith("/"):
            raise PermanentError(f"{where}: volumeMount {volume_name} needs an absolute mountPath")
        volume = volumes.get(volume_name)
        if volume is None:
            raise PermanentError(
                f"{where} mounts volume {volume_name}, which the pod does not define: "
                "fix the template"
            )
        if "emptyDir" in volume:
            scratch.append(mount_path)
            continue
        for source_key, kind, name_key in (
            ("secret", "Secret", "secretName"),
            ("configMap", "ConfigMap", "name"),
        ):
            if source_key in volume:
                source = volume[source_key] or {}
                ref = {"name": source.get(name_key), "optional": source.get("optional")}
                data = _lookup(maps[kind], kind, ref, where) or {}
                files.extend(
                    _volume_files(
                        source,
                        data,
                        mount_path,
                        str(mount.get("subPath") or ""),
                        kind == "Secret",
                        where,
                    )
                )
                break
        else:
            raise PermanentError(
                f"{where}: volume {volume_name} is of a kind sim_ctrl does not mount "
                f"({sorted(volume)}); use secret, configMap or emptyDir"
            )
    return files, scratch


def _volume_files(
    source: Manifest,
    data: dict[str, str],
    mount_path: str,
    sub_path: str,
    secret: bool,
    where: str,
) -> list[MountedFile]:
    mode = int(source.get("defaultMode", DEFAULT_FILE_MODE))
    items = source.get("items")
    entries = (
        [(str(i["key"]), str(i.get("path") or i["key"]), int(i.get("mode", mode))) for i in items]
        if items
        else [(key, key, mode) for key in sorted(data)]
    )
    files = []
    for key, path, file_mode in entries:
        if key not in data:
            raise PermanentError(f"{where}: a volume names key {key!r}, which is not there")
        if sub_path and path != sub_path:
            continue
        target = mount_path if sub_path else f"{mount_path.rstrip('/')}/{path}"
        files.append(MountedFile(target, data[key].encode(), file_mode, secret))
    return files


def _value_from(
    source: Manifest,
    var_name: str,
    where: str,
    context: GameContext,
    pod: str,
    ip_of: PodIp,
    maps: Maps,
) -> str | None:
    """Resolve `valueFrom`; None for an optional reference that is missing."""
    for ref_kind, kind in (("configMapKeyRef", "ConfigMap"), ("secretKeyRef", "Secret")):
        if ref_kind not in source:
            continue
        ref = source[ref_kind]
        data = _lookup(maps[kind], kind, ref, where)
        if data is None:
            return None
        key = str(ref.get("key"))
        if key not in data:
            if ref.get("optional"):
                return None
            raise PermanentError(
                f"{where}: env {var_name} refers to key {key!r} of {kind} {ref.get('name')}, "
                f"which has only {sorted(data)}: fix the template"
            )
        return data[key]
    if "fieldRef" in source:
        path = str(source["fieldRef"].get("fieldPath"))
        fields = {
            "metadata.name": lambda: pod,
            "metadata.namespace": lambda: context.namespace,
            "status.podIP": lambda: ip_of(pod),
            "status.hostIP": lambda: ip_of(pod),
            "spec.nodeName": socket.gethostname,
        }
        if path not in fields:
            raise PermanentError(f"{where}: env {var_name}: fieldRef {path} is not supported")
        return fields[path]()
    raise PermanentError(f"{where}: env {var_name}: unsupported valueFrom {sorted(source)}")


def _lookup(
    maps: dict[str, dict[str, str]], kind: str, ref: Any, where: str
) -> dict[str, str] | None:
    name = str(ref.get("name"))
    if name in maps:
        return maps[name]
    if ref.get("optional"):
        return None
    raise PermanentError(
        f"{where} refers to {kind} {name}, which is not among the game's objects: fix the template"
    )
