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

sim_ctrl's own commands (rcll-refbox, run-game, rcll-agent) are forked from
a pre-imported fork server (`forkserver`, `sim_ctrl.zygote`) instead of
exec'd, with the same argv, environment, working directory, log file,
session and exit status; anything else is exec'd, and so is everything when
the fork server cannot start or `SIM_CTRL_FORK_SERVER=0`.

The processes of a lockstep game all run on one CPU of the runner's
(`sim_ctrl.runner.placement`; `cpu_placement="off"` leaves it to the OS):
an exec'd process gets the affinity before exec, a forked one from the fork
server before it runs any code, and what they start inherits it.

A killed runner leaves nothing behind (`sim_ctrl.lifeline`): each process
gets a parent-death signal (a forked one from the fork server, which gets
one from the runner), and rcll-refbox, run-game and rcll-agent also
exit when the runner in `SIM_CTRL_RUNNER` is gone; each temporary workdir
names its runner, and a new backend removes those of runners that are gone.

Called by the controller (`sim_ctrl.runner.controller`) through the
`Backend` interface.
"""

from __future__ import annotations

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
from sim_ctrl.runner import placement
from sim_ctrl.runner.backends import forkserver, pods
from sim_ctrl.runner.backends.base import (
    Backend,
    ClaimIsLive,
    ContainerOutcome,
    GameContext,
    Handle,
    Manifest,
    WaitOutcome,
)
from sim_ctrl.runner.backends.pods import ServicePlan, image_repository, name_of

__all__ = [
    "CLAIM_ENV",
    "LOCAL_IMAGES",
    "NAMESPACE_ENV",
    "ContainerPlan",
    "GamePlan",
    "LocalBackend",
    "LocalHandle",
    "image_repository",
    "plan_game",
    "resolve_command",
]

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
CLAIM_ENV = "SIM_CTRL_CLAIM"
"""Set in every process: a digest of the claim it runs for (`GameContext.claim`), so
`cleanup` can tell leftovers of a dead claim from a running game."""
STORE_ENV = "SIM_CTRL_STORE"
"""Set in every process of a claimed game: the store digest (`GameContext.store`)."""
JOB_ENV = "SIM_CTRL_JOB"
"""Set in every process: the job name."""
SECRET_FILE_MODE = 0o600
"""Mode of a Secret volume's files locally (one copy per container, owner only)."""
POLL_SECONDS = 0.01
"""Wall seconds between checks whether a process ended (adds at most this to a game)."""
LOCAL_HOSTS = ("0.0.0.0", "localhost", "127.0.0.1")
"""Whole values rewritten to the game's address besides the Service names: "listen
everywhere" and "this pod" both mean the game's own address here."""
ADDRESS_ATTEMPTS = 64
"""Candidate loopback addresses tried before giving up (each is probed by binding)."""

# The loopback addresses handed out by this process. It is process-wide on
# purpose: the addresses are a machine resource shared by every backend
# instance and worker thread; the bind probe covers other processes.
_addresses_lock = threading.Lock()
_addresses_in_use: set[str] = set()


# ---- planning: pod plans -> processes (pure) ---------------------------------
@dataclass(frozen=True)
class LocalFile:
    """A volume file of a container, written into the game's workdir before it starts."""

    relative_path: str
    """Below the game's workdir."""
    content: bytes
    mode: int


@dataclass(frozen=True)
class ContainerPlan:
    """One container of the game as the process that will run it."""

    pod: str
    container: str
    argv: list[str]
    """command + args, command[0] resolved to an executable path."""
    env: dict[str, str]
    files: list[LocalFile] = field(default_factory=list)
    scratch_dirs: list[str] = field(default_factory=list)
    """Below the game's workdir: the container's emptyDir volumes."""


@dataclass(frozen=True)
class GamePlan:
    containers: list[ContainerPlan]


def service_hostnames(objects: list[Manifest], namespace: str) -> set[str]:
    """Every DNS name the game's Services answer to, as Kubernetes resolves them."""
    names: set[str] = set()
    for obj in objects:
        if obj.get("kind") == "Service":
            name = name_of(obj)
            names.update(ServicePlan(name, {}, []).hostnames(namespace))
    return names


def plan_game(
    objects: list[Manifest],
    context: GameContext,
    address: str,
    *,
    inherited: dict[str, str] | None = None,
    workdir: Path | None = None,
) -> GamePlan:
    """Turn rendered objects into the processes to start.

    Args:
        objects: the game's Kubernetes objects (read by `pods.plan_game`).
        context: the game's job name and namespace.
        address: the game's loopback address (hostnames are rewritten to it).
        inherited: the base environment (default: `INHERITED_ENV` of this
            process, with the venv's bin folder first on PATH).
        workdir: where volume files will be written (their mount paths in
            command, args and env are rewritten to below it); default: a
            placeholder, for planning without running.

    Returns:
        The processes to start, in manifest order.

    Raises:
        PermanentError: an image without a local command, a command that is
            not installed, a missing ConfigMap key, an unsupported feature.
    """
    base_env = default_environment() if inherited is None else dict(inherited)
    game = pods.plan_game(objects, context, pod_ip=lambda _pod: address)
    hosts = game.hostnames() | set(LOCAL_HOSTS)
    root = workdir or Path("/nonexistent-workdir")
    containers = [
        _plan_container(container, context, address, hosts, base_env, root)
        for container in game.containers
    ]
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
    planned: pods.ContainerPlan,
    context: GameContext,
    address: str,
    hosts: set[str],
    base_env: dict[str, str],
    workdir: Path,
) -> ContainerPlan:
    where = f"container {planned.name} of pod {planned.pod}"
    image = planned.image
    if image_repository(image) not in LOCAL_IMAGES:
        raise PermanentError(
            f"{where} uses image {image}, which has no local command: use the docker backend"
        )
    if not planned.command:
        raise PermanentError(
            f"{where} sets no command; the local backend cannot run the entrypoint of "
            f"{image}: set command in the template or use the docker backend"
        )
    if planned.cpu_limit is not None or planned.memory_limit is not None:
        log.debug("%s: %s: resource limits are ignored locally", context.namespace, where)
    if planned.working_dir:
        log.debug("%s: %s: workingDir is ignored locally", context.namespace, where)

    # Volume files and emptyDirs live below the workdir; their mount paths are
    # rewritten wherever they appear in argv and env (longest first).
    own = f"{planned.pod}/{planned.name}.files"
    files = [
        LocalFile(f"{own}{f.path}", f.content, SECRET_FILE_MODE if f.secret else f.mode)
        for f in planned.files
    ]
    scratch = [f"{planned.pod}/{planned.name}.scratch{path}" for path in planned.scratch_dirs]
    paths = {
        f.path: str(workdir / local.relative_path)
        for f, local in zip(planned.files, files, strict=True)
    }
    paths.update(
        {
            path: str(workdir / local)
            for path, local in zip(planned.scratch_dirs, scratch, strict=True)
        }
    )
    for f in planned.files:
        paths.setdefault(f.path.rsplit("/", 1)[0], str(workdir / own) + f.path.rsplit("/", 1)[0])

    def local_value(value: str) -> str:
        return _rewrite_paths(_rewrite_host(value, hosts, address), paths)

    env = dict(base_env)
    env["HOSTNAME"] = planned.pod
    env[NAMESPACE_ENV] = context.namespace
    env[JOB_ENV] = context.job_name
    if context.claim:
        env[CLAIM_ENV] = context.claim
        env[STORE_ENV] = context.store
    env.update({key: local_value(value) for key, value in planned.env.items()})

    executable = resolve_command(planned.command[0])
    if executable is None:
        raise PermanentError(
            f"{where} runs {planned.command[0]!r}, which is not installed here "
            f"(looked in {Path(sys.executable).parent} and on PATH): install it or "
            "use the docker backend"
        )
    rest = [local_value(part) for part in planned.argv[1:]]
    return ContainerPlan(
        pod=planned.pod,
        container=planned.name,
        argv=[executable, *rest],
        env=env,
        files=files,
        scratch_dirs=scratch,
    )


def _rewrite_host(value: str, hosts: set[str], address: str) -> str:
    if value in hosts:
        return address
    host, sep, port = value.rpartition(":")
    if sep and host in hosts and port.isdigit():
        return f"{address}:{port}"
    return value


def _rewrite_paths(value: str, paths: dict[str, str]) -> str:
    """Mount paths (whole path components, longest first) to their local copies."""
    if not paths:
        return value
    pattern = "|".join(re.escape(p) for p in sorted(paths, key=len, reverse=True))
    return re.sub(rf"(?<![\w./-])({pattern})(?=/|$|[^\w.-])", lambda m: paths[m.group(1)], value)


def _service_ports(service: Manifest) -> list[int]:
    ports = []
    for entry in (service.get("spec") or {}).get("ports") or []:
        port = int(entry["port"])
        target = entry.get("targetPort", port)
        if isinstance(target, int) and target != port:
            raise PermanentError(
                f"service {name_of(service)} maps port {port} to {target}; the local backend "
                "cannot remap ports: use the same port or the docker backend"
            )
        ports.append(port)
    return ports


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
    popen: subprocess.Popen[bytes] | forkserver.ForkedChild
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
    file_dirs: list[Path] = field(default_factory=list)
    """The containers' volume files (Secrets among them): removed at teardown, also
    when the logs are retained."""
    torn_down: bool = False
    placement: placement.Placement | None = None
    """The CPUs every process of the game runs on (None: the OS chooses)."""

    def log_path(self, pod: str, container: str) -> Path:
        return self.workdir / pod / f"{container}.log"


class LocalBackend(Backend):
    """Runs each container as a local process (see the module docstring).

    Args:
        logs_dir: keep each game's logs in `<logs_dir>/<namespace>/` (the
            `--retain-logs` case); None: a temporary folder removed at teardown.
        teardown_timeout: wall seconds between SIGTERM and SIGKILL.
        poll_seconds: wall seconds between checks whether processes ended.
        fork_server: fork sim_ctrl's own commands from the fork server (None:
            `forkserver.fork_server_enabled()`, i.e. unless SIM_CTRL_FORK_SERVER=0).
        cpu_placement: "auto" (a lockstep game's processes on one CPU) or "off"
            (None: `placement.placement_mode()`, i.e. SIM_CTRL_CPU_PLACEMENT or auto).
        placer: hands out the CPUs (default: the runner's, shared by its backends).

    Raises:
        ValueError: an unknown `cpu_placement`.
    """

    name = "local"

    def __init__(
        self,
        logs_dir: Path | None = None,
        *,
        teardown_timeout: float = TEARDOWN_TIMEOUT_SECONDS,
        poll_seconds: float = POLL_SECONDS,
        fork_server: bool | None = None,
        cpu_placement: str | None = None,
        placer: placement.Placer | None = None,
    ):
        self.logs_dir = logs_dir
        self.cpu_placement = placement.placement_mode(cpu_placement)
        self.placer = placer
        self.teardown_timeout = teardown_timeout
        self.poll_seconds = poll_seconds
        self.fork_server = forkserver.fork_server_enabled() if fork_server is None else fork_server
        lifeline.sweep_workdirs(Path(tempfile.gettempdir()), WORKDIR_PREFIX)

    def launch(self, objects: list[Manifest], context: GameContext) -> LocalHandle:
        """Start one process per container.

        Raises:
            PermanentError: see `plan_game`.
            TemporaryError: no free address, or a process could not be started.
        """
        address = allocate_address(context.namespace, declared_ports(objects))
        try:
            handle = LocalHandle(
                context, address, self._workdir(context), self.logs_dir is not None
            )
        except BaseException:
            release_address(address)
            raise
        try:
            plan = plan_game(objects, context, address, workdir=handle.workdir)
            handle.placement = placement.place_game(
                self.cpu_placement, [(c.argv, c.env) for c in plan.containers], self.placer
            )
            for container in plan.containers:
                handle.file_dirs.extend(_write_files(handle.workdir, container))
                handle.processes.append(self._start(handle, container))
        except BaseException:
            self.teardown(handle)
            raise
        log.info(
            "%s: started %d processes on %s, %s (%s)",
            context.namespace,
            len(handle.processes),
            address,
            placement.describe(handle.placement),
            handle.workdir,
        )
        return handle

    def wait(self, handle: Handle, sufficient_containers: list[str], timeout: float) -> WaitOutcome:
        """Poll until every sufficient container ended (all containers if none are named).

        Raises:
            PermanentError: a sufficient container names no container of the game.
        """
        local = self._own(handle)
        targets = pods.match_sufficient(
            local.processes, sufficient_containers, lambda p: (p.key, p.container)
        )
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
            if local.placement is not None:
                (self.placer or placement.placer()).release(local.placement)
            for folder in local.file_dirs:
                shutil.rmtree(folder, ignore_errors=True)
            if not local.retain:
                shutil.rmtree(local.workdir, ignore_errors=True)
        log.debug("%s: torn down", local.context.namespace)

    def cleanup(self, store: str, is_live: ClaimIsLive) -> list[str]:
        """Kill the processes of `store`'s games whose claims are dead.

        Finds them by their environment (`STORE_ENV`, `JOB_ENV`, `CLAIM_ENV`,
        readable for this user's processes), SIGTERMs their process groups
        and SIGKILLs what is left after the teardown timeout.
        """
        games: dict[tuple[str, str, str], list[int]] = {}
        for pid, env in _game_processes():
            if env.get(STORE_ENV) != store or not env.get(CLAIM_ENV):
                continue
            key = (env.get(JOB_ENV, ""), env[CLAIM_ENV], env.get(NAMESPACE_ENV, ""))
            games.setdefault(key, []).append(pid)
        removed = []
        for (job_name, claim, namespace), pids in sorted(games.items()):
            if is_live(job_name, claim):
                continue
            groups = {_group_of(pid) for pid in pids} - {None, os.getpgrp()}
            for sig in (signal.SIGTERM, signal.SIGKILL):
                for group in groups:
                    with contextlib.suppress(ProcessLookupError, PermissionError):
                        os.killpg(group, sig)  # type: ignore[arg-type]
                deadline = time.monotonic() + self.teardown_timeout
                while any(_alive(pid) for pid in pids) and time.monotonic() < deadline:
                    time.sleep(self.poll_seconds)
            removed.append(f"{namespace} ({job_name}): killed {len(pids)} process(es)")
        return removed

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

    def forks(self, plan: ContainerPlan) -> bool:
        """Whether the container's process is to be forked (sim_ctrl's own command)."""
        return self.fork_server and forkserver.forkable(plan.argv)

    def _start(self, handle: LocalHandle, plan: ContainerPlan) -> _Process:
        path = handle.log_path(plan.pod, plan.container)
        path.parent.mkdir(parents=True, exist_ok=True)
        log_file = path.open("wb")
        env = {**plan.env, **lifeline.child_environment()}
        name = handle.context.namespace
        if self.forks(plan):
            server = forkserver.shared(default_environment())
            if server is not None:
                try:
                    child = server.spawn(
                        plan.argv, env, handle.workdir, log_file.fileno(), handle.placement
                    )
                except forkserver.ForkServerError as error:
                    log.debug("%s: %s/%s is exec'd: %s", name, plan.pod, plan.container, error)
                else:
                    log.debug(
                        "%s: %s/%s is pid %d (forked)", name, plan.pod, plan.container, child.pid
                    )
                    return _Process(plan.pod, plan.container, child, path, log_file)
        try:
            popen = subprocess.Popen(
                plan.argv,
                env=env,
                cwd=handle.workdir,
                stdin=subprocess.DEVNULL,
                stdout=log_file,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                # SIGKILLed when the starting thread ends: start and tear down in one thread.
                # The affinity is set before exec: the process and all it starts inherit it.
                preexec_fn=placement.affinity_hook(handle.placement, lifeline.parent_death_hook()),
            )
        except OSError as error:
            log_file.close()
            raise TemporaryError(
                f"cannot start container {plan.container} of pod {plan.pod} "
                f"({plan.argv[0]}): {error}"
            ) from error
        log.debug("%s: %s/%s is pid %d", name, plan.pod, plan.container, popen.pid)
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


def _game_processes() -> list[tuple[int, dict[str, str]]]:
    """(pid, environment) of this user's processes that belong to a game."""
    found = []
    marker = f"{CLAIM_ENV}=".encode()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            raw = (entry / "environ").read_bytes()
        except OSError:
            continue
        if marker not in raw:
            continue
        env = dict(
            item.decode("utf-8", "replace").partition("=")[::2] for item in raw.split(b"\0") if item
        )
        found.append((int(entry.name), env))
    return found


def _group_of(pid: int) -> int | None:
    try:
        return os.getpgid(pid)
    except ProcessLookupError:
        return None


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


def _write_files(workdir: Path, plan: ContainerPlan) -> list[Path]:
    """Write a container's volume files (owner-only folders); return the folders to remove."""
    folders: list[Path] = []
    for relative in {
        f.relative_path.split("/", 2)[0] + "/" + f.relative_path.split("/", 2)[1]
        for f in plan.files
    }:
        folders.append(workdir / relative)
    for local_file in plan.files:
        path = workdir / local_file.relative_path
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, local_file.mode)
        with os.fdopen(descriptor, "wb") as out:
            out.write(local_file.content)
        os.chmod(path, local_file.mode)  # the umask may have narrowed it; never widen a Secret
    for scratch in plan.scratch_dirs:
        (workdir / scratch).mkdir(parents=True, exist_ok=True, mode=0o700)
    return folders


def _exit_code(process: _Process) -> int | None:
    """The exit code (negative: killed by that signal) without reaping the process."""
    if isinstance(process.popen, forkserver.ForkedChild):
        return process.popen.poll()  # reported by the fork server, which reaps it on wait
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
