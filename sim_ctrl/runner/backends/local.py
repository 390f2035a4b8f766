"""The local backend: a game's containers as processes on this machine.

The embedded default of `run-sim-jobs` (DESIGN "Backends"). `launch` turns
the rendered Pods into one process per container: the container's
`command` + `args`, resolved in the venv's bin folder first (so
`rcll-refbox`, `run-game` and `rcll-agent` of this installation run), then
on PATH; its `env` (plain values, ConfigMap and Secret references,
`fieldRef`s) on top of a minimal inherited environment. Only images of
`LOCAL_IMAGES` have local commands; any other image is a `PermanentError`
that tells the organizer to use the docker backend.

Networking: each game gets its own loopback address 127.a.b.c (all of
127/8 is loopback on Linux). Every Service name of the game, in any of its
DNS forms, and "0.0.0.0", "localhost" and "127.0.0.1" are rewritten to that
address wherever they are the whole value of an env var or an argument
(also as `name:port`). So the refbox of one game listens on, say,
127.23.4.5:4444 and the next game's on 127.81.9.200:4444, side by side.

Each process runs in its own session (process group), with stdout and
stderr in `<workdir>/<pod>/<container>.log`; the workdir is a temporary
folder removed at teardown, or `<logs_dir>/<namespace>` kept when logs are
retained. `teardown` SIGTERMs every process group, waits up to the teardown
timeout, SIGKILLs what is left, closes the files and releases the address.

Limits, each a clear error rather than a silent difference: initContainers
and ports a Service remaps (port != targetPort) are refused; volumes and
resource limits are ignored (logged). Processes carry `SIM_CTRL_NAMESPACE`
in their environment (which game) and `SIM_CTRL_RUNNER` (which runner).

A killed runner leaves nothing behind (`sim_ctrl.lifeline`): each process
gets a parent-death signal, and rcll-refbox, run-game and rcll-agent also
exit when the runner in `SIM_CTRL_RUNNER` is gone; each temporary workdir
names its runner, and a new backend removes those of runners that are gone.

Called by the controller (`sim_ctrl.runner.controller`) through the
`Backend` interface.
"""

from __future__ import annotations

import base64
import contextlib
import logging
import os
import random
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from sim_ctrl import lifeline
from sim_ctrl.config import TEARDOWN_TIMEOUT_SECONDS
from sim_ctrl.errors import PermanentError, TemporaryError
from sim_ctrl.runner.backends.base import (
    Backend,
    ContainerOutcome,
    GameContext,
    Handle,
    Manifest,
    WaitOutcome,
)

log = logging.getLogger(__name__)

LOCAL_IMAGES = frozenset({"sim-ctrl/rcll-sim", "sim-ctrl/agent"})
"""Images (without registry and tag) whose commands are installed with sim_ctrl."""
INHERITED_ENV = (
    "PATH",
    "HOME",
    "LANG",
    "LC_ALL",
    "LC_CTYPE",
    "TZ",
    "TMPDIR",
    "PYTHONPATH",
    "PYTHONHOME",
    "LD_LIBRARY_PATH",
)
"""The runner's variables a process inherits; nothing else leaks in (no SIM_CTRL_*,
no RCLL_REFBOX_* of the runner), as a container starts from its image's env."""
NAMESPACE_ENV = "SIM_CTRL_NAMESPACE"
"""Set in every process: which game it belongs to."""
WORKDIR_PREFIX = "sim-ctrl-"
"""Temporary workdirs are `<TMPDIR>/sim-ctrl-<namespace>-<random>`."""
POLL_SECONDS = 0.01
"""Wall seconds between checks whether a process ended (adds at most this to a game)."""
LOCAL_HOSTS = ("0.0.0.0", "localhost", "127.0.0.1")
"""Whole values rewritten to the game's address besides the Service names: "listen
everywhere" and "this pod" both mean the game's own address here."""
ADDRESS_ATTEMPTS = 64
"""Candidate loopback addresses tried before giving up (each is probed by binding)."""

_VAR_REF = re.compile(r"\$\$|\$\(([A-Za-z_][A-Za-z0-9_.-]*)\)")

# The loopback addresses handed out by this process. It is process-wide on
# purpose: the addresses are a machine resource shared by every backend
# instance and worker thread; the bind probe covers other processes.
_addresses_lock = threading.Lock()
_addresses_in_use: set[str] = set()


# ---- planning: manifests -> processes (pure) --------------------------------
@dataclass(frozen=True)
class ContainerPlan:
    """One container of the game as the process that will run it."""

    pod: str
    container: str
    argv: list[str]
    """command + args, command[0] resolved to an executable path."""
    env: dict[str, str]


@dataclass(frozen=True)
class GamePlan:
    containers: list[ContainerPlan]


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


def service_hostnames(objects: list[Manifest], namespace: str) -> set[str]:
    """Every DNS name the game's Services answer to, as Kubernetes resolves them."""
    names: set[str] = set()
    for obj in objects:
        if obj.get("kind") != "Service":
            continue
        name = _name_of(obj)
        names.update(
            {
                name,
                f"{name}.{namespace}",
                f"{name}.{namespace}.svc",
                f"{name}.{namespace}.svc.cluster.local",
            }
        )
    return names


def plan_game(
    objects: list[Manifest],
    context: GameContext,
    address: str,
    *,
    inherited: dict[str, str] | None = None,
) -> GamePlan:
    """Turn rendered objects into the processes to start.

    Args:
        objects: the game's Kubernetes objects (Pods, Services, ConfigMaps,
            Secrets; other kinds are ignored).
        context: the game's job name and namespace.
        address: the game's loopback address (hostnames are rewritten to it).
        inherited: the base environment (default: `INHERITED_ENV` of this
            process, with the venv's bin folder first on PATH).

    Returns:
        The processes to start, in manifest order.

    Raises:
        PermanentError: an image without a local command, a command that is
            not installed, a missing ConfigMap key, an unsupported feature.
    """
    base_env = default_environment() if inherited is None else dict(inherited)
    config_maps: dict[str, dict[str, str]] = {}
    secrets: dict[str, dict[str, str]] = {}
    pods: list[Manifest] = []
    for obj in objects:
        kind = obj.get("kind")
        if kind == "ConfigMap":
            config_maps[_name_of(obj)] = {
                str(k): str(v) for k, v in (obj.get("data") or {}).items()
            }
        elif kind == "Secret":
            secrets[_name_of(obj)] = _secret_data(obj)
        elif kind == "Service":
            pass  # its names are rewritten to the game's address (service_hostnames)
        elif kind == "Pod":
            pods.append(obj)
        else:
            log.debug("%s: ignoring a %s object (not run locally)", context.namespace, kind)
    hosts = service_hostnames(objects, context.namespace) | set(LOCAL_HOSTS)
    containers: list[ContainerPlan] = []
    for pod in pods:
        pod_name = _name_of(pod)
        spec = pod.get("spec") or {}
        if spec.get("initContainers"):
            raise PermanentError(
                f"pod {pod_name} has initContainers, which the local backend does not run: "
                "use the docker backend"
            )
        if spec.get("volumes"):
            log.debug("%s: pod %s: volumes are ignored locally", context.namespace, pod_name)
        for container in spec.get("containers") or []:
            plan = _plan_container(
                pod_name,
                container,
                context,
                address,
                hosts,
                base_env,
                config_maps,
                secrets,
            )
            containers.append(plan)
    if not containers:
        raise PermanentError(f"game {context.job_name}: the manifests define no containers")
    return GamePlan(containers)


def declared_ports(objects: list[Manifest]) -> list[int]:
    """The TCP ports the game's Services and containers declare (probed on its address).

    Raises:
        PermanentError: a Service maps a port to another target port.
    """
    ports: list[int] = []
    for obj in objects:
        if obj.get("kind") == "Service":
            ports.extend(_service_ports(obj))
        elif obj.get("kind") == "Pod":
            for container in (obj.get("spec") or {}).get("containers") or []:
                ports.extend(
                    int(p["containerPort"])
                    for p in container.get("ports") or []
                    if p.get("containerPort") and p.get("protocol", "TCP") == "TCP"
                )
    return sorted(set(ports))


def default_environment() -> dict[str, str]:
    """`INHERITED_ENV` of this process, with the venv's bin folder first on PATH."""
    env = {name: os.environ[name] for name in INHERITED_ENV if name in os.environ}
    bin_dir = str(Path(sys.executable).parent)
    path = env.get("PATH", os.defpath)
    env["PATH"] = path if path.split(os.pathsep)[0] == bin_dir else bin_dir + os.pathsep + path
    return env


def resolve_command(command: str) -> str | None:
    """The executable for `command`: the venv's bin folder first, then PATH."""
    if os.sep in command:
        return command if os.access(command, os.X_OK) and Path(command).is_file() else None
    found = shutil.which(command, path=str(Path(sys.executable).parent))
    return found or shutil.which(command)


def _plan_container(
    pod: str,
    container: Manifest,
    context: GameContext,
    address: str,
    hosts: set[str],
    base_env: dict[str, str],
    config_maps: dict[str, dict[str, str]],
    secrets: dict[str, dict[str, str]],
) -> ContainerPlan:
    name = str(container.get("name") or "")
    where = f"container {name} of pod {pod}"
    image = str(container.get("image") or "")
    command = [str(part) for part in container.get("command") or []]
    args = [str(part) for part in container.get("args") or []]
    if image_repository(image) not in LOCAL_IMAGES:
        raise PermanentError(
            f"{where} uses image {image}, which has no local command: use the docker backend"
        )
    if not command:
        raise PermanentError(
            f"{where} sets no command; the local backend cannot run the entrypoint of "
            f"{image}: set command in the template or use the docker backend"
        )
    if container.get("resources"):
        log.debug("%s: %s: resource limits are ignored locally", context.namespace, where)

    env = dict(base_env)
    env["HOSTNAME"] = pod
    env[NAMESPACE_ENV] = context.namespace
    defined: dict[str, str] = {}
    for source in container.get("envFrom") or []:
        prefix = str(source.get("prefix") or "")
        if "configMapRef" in source:
            ref = source["configMapRef"]
            data = _lookup(config_maps, "ConfigMap", ref, where)
        elif "secretRef" in source:
            ref = source["secretRef"]
            data = _lookup(secrets, "Secret", ref, where)
        else:
            raise PermanentError(f"{where}: unsupported envFrom entry {source}")
        defined.update({prefix + key: value for key, value in (data or {}).items()})
    for var in container.get("env") or []:
        var_name = str(var["name"])
        if "value" in var:
            value = _expand(str(var["value"]), defined)
        elif "valueFrom" in var:
            resolved = _value_from(
                var["valueFrom"],
                var_name,
                where,
                context,
                pod,
                address,
                maps={
                    "ConfigMap": config_maps,
                    "Secret": secrets,
                },
            )
            if resolved is None:
                continue
            value = resolved
        else:
            value = ""
        defined[var_name] = value
    env.update({key: _rewrite_host(value, hosts, address) for key, value in defined.items()})

    executable = resolve_command(command[0])
    if executable is None:
        raise PermanentError(
            f"{where} runs {command[0]!r}, which is not installed here "
            f"(looked in {Path(sys.executable).parent} and on PATH): install it or "
            "use the docker backend"
        )
    rest = [_rewrite_host(_expand(part, env), hosts, address) for part in command[1:] + args]
    return ContainerPlan(pod=pod, container=name, argv=[executable, *rest], env=env)


def _value_from(
    source: Manifest,
    var_name: str,
    where: str,
    context: GameContext,
    pod: str,
    address: str,
    maps: dict[str, dict[str, dict[str, str]]],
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
            "metadata.name": pod,
            "metadata.namespace": context.namespace,
            "status.podIP": address,
            "status.hostIP": address,
            "spec.nodeName": socket.gethostname(),
        }
        if path not in fields:
            raise PermanentError(f"{where}: env {var_name}: fieldRef {path} is not known locally")
        return fields[path]
    raise PermanentError(f"{where}: env {var_name}: unsupported valueFrom {sorted(source)}")


def _lookup(
    maps: dict[str, dict[str, str]], kind: str, ref: Manifest, where: str
) -> dict[str, str] | None:
    name = str(ref.get("name"))
    if name in maps:
        return maps[name]
    if ref.get("optional"):
        return None
    raise PermanentError(
        f"{where} refers to {kind} {name}, which is not among the game's objects: fix the template"
    )


def _expand(value: str, env: dict[str, str]) -> str:
    """Kubernetes `$(VAR)` expansion: defined variables are substituted, `$$` is `$`,
    unknown references stay as they are."""

    def substitute(match: re.Match[str]) -> str:
        if match.group(0) == "$$":
            return "$"
        return env.get(match.group(1), match.group(0))

    return _VAR_REF.sub(substitute, value)


def _rewrite_host(value: str, hosts: set[str], address: str) -> str:
    if value in hosts:
        return address
    host, sep, port = value.rpartition(":")
    if sep and host in hosts and port.isdigit():
        return f"{address}:{port}"
    return value


def _service_ports(service: Manifest) -> list[int]:
    ports = []
    for entry in (service.get("spec") or {}).get("ports") or []:
        port = int(entry["port"])
        target = entry.get("targetPort", port)
        if isinstance(target, int) and target != port:
            raise PermanentError(
                f"service {_name_of(service)} maps port {port} to {target}; the local backend "
                "cannot remap ports: use the same port or the docker backend"
            )
        ports.append(port)
    return ports


def _secret_data(secret: Manifest) -> dict[str, str]:
    data = {
        str(k): base64.b64decode(str(v)).decode("utf-8", "replace")
        for k, v in (secret.get("data") or {}).items()
    }
    data.update({str(k): str(v) for k, v in (secret.get("stringData") or {}).items()})
    return data


def _name_of(obj: Manifest) -> str:
    name = (obj.get("metadata") or {}).get("name")
    if not name:
        raise PermanentError(f"a {obj.get('kind')} object has no metadata.name: fix the template")
    return str(name)


# ---- loopback addresses --------------------------------------------------------
def allocate_address(namespace: str, ports: list[int]) -> str:
    """Pick a free loopback address 127.a.b.c (a >= 1) for one game.

    Candidates come from a generator seeded with the namespace and this
    process id; one is taken when no other game of this process holds it
    and every port in `ports` can be bound on it (so a game of another
    runner on the machine is not disturbed either).

    Raises:
        TemporaryError: no free address after `ADDRESS_ATTEMPTS` candidates.
    """
    chooser = random.Random(f"{os.getpid()}:{namespace}:{time.monotonic_ns()}")
    with _addresses_lock:
        for _ in range(ADDRESS_ATTEMPTS):
            address = (
                f"127.{chooser.randint(1, 254)}.{chooser.randint(0, 255)}.{chooser.randint(1, 254)}"
            )
            if address not in _addresses_in_use and _ports_free(address, ports):
                _addresses_in_use.add(address)
                return address
    raise TemporaryError(f"no free loopback address for {namespace} with ports {ports}")


def release_address(address: str) -> None:
    with _addresses_lock:
        _addresses_in_use.discard(address)


def _ports_free(address: str, ports: list[int]) -> bool:
    for port in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
            # As the servers do (asyncio sets SO_REUSEADDR): a TIME_WAIT leftover is no clash.
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind((address, port))
            except OSError:
                return False
    return True


# ---- running -----------------------------------------------------------------------
@dataclass(eq=False)
class _Process:
    pod: str
    container: str
    popen: subprocess.Popen[bytes]
    log_path: Path
    log_file: IO[bytes]

    @property
    def key(self) -> str:
        return f"{self.pod}/{self.container}"


@dataclass(eq=False)
class LocalHandle(Handle):
    context: GameContext
    address: str
    workdir: Path
    retain: bool
    processes: list[_Process] = field(default_factory=list)
    torn_down: bool = False

    def log_path(self, pod: str, container: str) -> Path:
        return self.workdir / pod / f"{container}.log"


class LocalBackend(Backend):
    """Runs each container as a local process (see the module docstring).

    Args:
        logs_dir: keep each game's logs in `<logs_dir>/<namespace>/` (the
            `--retain-logs` case); None: a temporary folder removed at teardown.
        teardown_timeout: wall seconds between SIGTERM and SIGKILL.
        poll_seconds: wall seconds between checks whether processes ended.
    """

    name = "local"

    def __init__(
        self,
        logs_dir: Path | None = None,
        *,
        teardown_timeout: float = TEARDOWN_TIMEOUT_SECONDS,
        poll_seconds: float = POLL_SECONDS,
    ):
        self.logs_dir = logs_dir
        self.teardown_timeout = teardown_timeout
        self.poll_seconds = poll_seconds
        lifeline.sweep_workdirs(Path(tempfile.gettempdir()), WORKDIR_PREFIX)

    def launch(self, objects: list[Manifest], context: GameContext) -> LocalHandle:
        """Start one process per container.

        Raises:
            PermanentError: see `plan_game`.
            TemporaryError: no free address, or a process could not be started.
        """
        address = allocate_address(context.namespace, declared_ports(objects))
        try:
            plan = plan_game(objects, context, address)
            handle = LocalHandle(
                context, address, self._workdir(context), self.logs_dir is not None
            )
        except BaseException:
            release_address(address)
            raise
        try:
            for container in plan.containers:
                handle.processes.append(self._start(handle, container))
        except BaseException:
            self.teardown(handle)
            raise
        log.info(
            "%s: started %d processes on %s (%s)",
            context.namespace,
            len(handle.processes),
            address,
            handle.workdir,
        )
        return handle

    def wait(self, handle: Handle, sufficient_containers: list[str], timeout: float) -> WaitOutcome:
        """Poll until every sufficient container ended (all containers if none are named).

        Raises:
            PermanentError: a sufficient container names no container of the game.
        """
        local = self._own(handle)
        targets = self._match(local, sufficient_containers)
        deadline = time.monotonic() + max(0.0, timeout)
        while True:
            finished = all(_exit_code(p) is not None for p in targets)
            now = time.monotonic()
            if finished or now >= deadline:
                break
            time.sleep(min(self.poll_seconds, deadline - now))
        return WaitOutcome(
            finished=finished,
            timed_out=not finished,
            containers=[_outcome(p) for p in local.processes],
        )

    def logs(self, handle: Handle, pod: str, container: str) -> str:
        """The container's output so far; "" when it wrote nothing (or logs are gone)."""
        path = self._own(handle).log_path(pod, container)
        try:
            return path.read_text(encoding="utf-8", errors="replace")
        except FileNotFoundError:
            return ""

    def teardown(self, handle: Handle) -> None:
        """SIGTERM every process group, SIGKILL after the teardown timeout, clean up.

        Safe to call twice and never raises for what is already gone.
        """
        local = self._own(handle)
        if local.torn_down:
            return
        local.torn_down = True
        try:
            self._stop(local.processes)
        finally:
            for process in local.processes:
                process.log_file.close()
            release_address(local.address)
            if not local.retain:
                shutil.rmtree(local.workdir, ignore_errors=True)
        log.debug("%s: torn down", local.context.namespace)

    # ---- helpers ---------------------------------------------------------------
    def _workdir(self, context: GameContext) -> Path:
        if self.logs_dir is None:
            workdir = Path(tempfile.mkdtemp(prefix=f"{WORKDIR_PREFIX}{context.namespace}-"))
            lifeline.mark_workdir(workdir)
            return workdir
        workdir = self.logs_dir / context.namespace
        again = 1
        while workdir.exists():  # a job requeued with fresh tries plays under the same namespace
            again += 1
            workdir = self.logs_dir / f"{context.namespace}.{again}"
        workdir.mkdir(parents=True)
        return workdir

    def _start(self, handle: LocalHandle, plan: ContainerPlan) -> _Process:
        path = handle.log_path(plan.pod, plan.container)
        path.parent.mkdir(parents=True, exist_ok=True)
        log_file = path.open("wb")
        try:
            popen = subprocess.Popen(
                plan.argv,
                env={**plan.env, **lifeline.child_environment()},
                cwd=handle.workdir,
                stdin=subprocess.DEVNULL,
                stdout=log_file,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                # SIGKILLed when the starting thread ends: start and tear down in one thread.
                preexec_fn=lifeline.parent_death_hook(),
            )
        except OSError as error:
            log_file.close()
            raise TemporaryError(
                f"cannot start container {plan.container} of pod {plan.pod} "
                f"({plan.argv[0]}): {error}"
            ) from error
        log.debug(
            "%s: %s/%s is pid %d", handle.context.namespace, plan.pod, plan.container, popen.pid
        )
        return _Process(plan.pod, plan.container, popen, path, log_file)

    def _stop(self, processes: list[_Process]) -> None:
        # Signal the groups, not only the leaders: a container's command may fork.
        # Leaders are reaped only at the very end, so their pids (the group ids)
        # cannot be reused by another process while we signal.
        for process in processes:
            _signal_group(process, signal.SIGTERM)
        deadline = time.monotonic() + self.teardown_timeout
        while any(_exit_code(p) is None for p in processes) and time.monotonic() < deadline:
            time.sleep(self.poll_seconds)
        for process in processes:
            if _exit_code(process) is None:
                log.warning("%s did not stop on SIGTERM; killing it", process.key)
            _signal_group(process, signal.SIGKILL)  # also whatever the leader left behind
        for process in processes:
            try:
                process.popen.wait(timeout=self.teardown_timeout)
            except subprocess.TimeoutExpired:
                log.error("%s (pid %d) survived SIGKILL", process.key, process.popen.pid)

    @staticmethod
    def _own(handle: Handle) -> LocalHandle:
        if not isinstance(handle, LocalHandle):
            raise TypeError(f"not a local backend handle: {handle!r}")
        return handle

    @staticmethod
    def _match(handle: LocalHandle, names: list[str]) -> list[_Process]:
        if not names:
            return list(handle.processes)
        targets = []
        for name in names:
            matches = [p for p in handle.processes if name in (p.key, p.container)]
            if not matches:
                known = ", ".join(p.key for p in handle.processes)
                raise PermanentError(
                    f"sufficient container {name!r} is not in the game (containers: {known}): "
                    "fix sufficient_containers in the game template"
                )
            targets.extend(matches)
        return targets


def _exit_code(process: _Process) -> int | None:
    """The exit code (negative: killed by that signal) without reaping the process."""
    if process.popen.returncode is not None:
        return process.popen.returncode
    try:
        info = os.waitid(os.P_PID, process.popen.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
    except ChildProcessError:  # reaped elsewhere already
        return process.popen.poll()
    if info is None:
        return None
    return info.si_status if info.si_code == os.CLD_EXITED else -info.si_status


def _outcome(process: _Process) -> ContainerOutcome:
    code = _exit_code(process)
    if code is None:
        return ContainerOutcome(process.pod, process.container, "running")
    if code < 0:
        # As Kubernetes reports it: 128 + the signal number.
        return ContainerOutcome(
            process.pod,
            process.container,
            "terminated",
            128 - code,
            f"killed by {signal.Signals(-code).name}",
        )
    return ContainerOutcome(
        process.pod, process.container, "terminated", code, "Completed" if code == 0 else "Error"
    )


def _signal_group(process: _Process, signum: signal.Signals) -> None:
    # The group id is the leader's pid (start_new_session); the leader is not reaped
    # before teardown ends, so the id still belongs to this container's group.
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(process.popen.pid, signum)
