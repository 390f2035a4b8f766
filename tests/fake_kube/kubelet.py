"""A fake kubelet: runs the pods created in a `FakeCluster` as local processes.

Each pod is planned with the local backend's pod planning (the same
reading of env, ConfigMaps, Secrets and Service names into processes) with
the objects of its namespace; all pods of a namespace share one loopback
address, so Service names resolve as they would in the cluster. Every line
a container prints is kept with an RFC 3339 timestamp (what
pods/{name}/log?timestamps=true serves), and the pod's status is written
back as a real kubelet does: Pending with ContainerCreating, Running with
the containers' start times, each container Terminated with its exit code
and reason, the phase Succeeded or Failed. Deleting a pod (or its
namespace) stops its processes: SIGTERM, then SIGKILL.

Faults: `pull_fails` (a predicate on pod and image: those pods wait in
ErrImagePull, then ImagePullBackOff), `unschedulable` (a predicate on pods: PodScheduled False,
Unschedulable), `hold` (a predicate: such pods stay in ContainerCreating
until `release`).
"""

from __future__ import annotations

import contextlib
import inspect
import os
import signal
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

from fake_kube.server import FakeCluster, Obj, now_rfc3339
from sim_ctrl import lifeline
from sim_ctrl.runner.backends.base import GameContext
from sim_ctrl.runner.backends.local import (
    allocate_address,
    declared_ports,
    plan_game,
    release_address,
)

_PLAN_WRITES_FILES = "workdir" in inspect.signature(plan_game).parameters
"""Whether the local backend's planning places volume files below a workdir."""
STOP_SECONDS = 5.0
POLL_SECONDS = 0.02
"""Wall seconds between checks whether a container ended."""
"""Grace between SIGTERM and SIGKILL when a pod is deleted."""

PodPredicate = Callable[[Obj], bool]


def timestamp() -> str:
    now = datetime.now(UTC)
    return now.strftime("%Y-%m-%dT%H:%M:%S.") + f"{now.microsecond:06d}000Z"


class _Container:
    def __init__(self, name: str, popen: subprocess.Popen[bytes], log_path: Path) -> None:
        self.name = name
        self.popen = popen
        self.log_path = log_path
        self.started = now_rfc3339()
        self.reader: threading.Thread | None = None


class FakeKubelet:
    """Runs the cluster's pods (see the module docstring); a context manager."""

    def __init__(self, cluster: FakeCluster, workdir: Path | None = None) -> None:
        self.cluster = cluster
        self.workdir = workdir or Path(tempfile.mkdtemp(prefix="fake-kubelet-"))
        self.pull_fails: Callable[[Obj, str], bool] | None = None
        """(pod, image) -> whether pulling the image fails (ErrImagePull, ImagePullBackOff)."""
        self.unschedulable: PodPredicate | None = None
        self.hold: PodPredicate | None = None
        self._released = threading.Event()
        self._lock = threading.Lock()
        self._running: dict[tuple[str, str], list[_Container]] = {}
        self._deleted: set[tuple[str, str]] = set()
        self._addresses: dict[str, tuple[str, int]] = {}
        self.started_pods: list[tuple[str, str]] = []

    def __enter__(self) -> FakeKubelet:
        self.cluster.listeners.append(self._on_event)
        self.cluster.log_reader = self.read_log
        return self

    def __exit__(self, *exc: object) -> None:
        self.cluster.listeners.remove(self._on_event)
        with self._lock:
            running = list(self._running.items())
        for key, containers in running:
            self._stop(containers)
            self._free(key[0])

    def release(self) -> None:
        """Let held pods start."""
        self.hold = None
        self._released.set()

    # ---- events --------------------------------------------------------------------
    def _on_event(self, event: str, pod: Obj) -> None:
        if event == "ADDED":
            threading.Thread(target=self._run_pod, args=(pod,), daemon=True).start()
        elif event == "DELETING":
            self._delete(pod)

    def _key(self, pod: Obj) -> tuple[str, str]:
        return pod["metadata"]["namespace"], pod["metadata"]["name"]

    def _status(self, pod: Obj, **status: Any) -> None:
        namespace, name = self._key(pod)
        with self._lock:
            if (namespace, name) in self._deleted:
                return
        with contextlib.suppress(Exception):  # the pod may be gone already
            self.cluster.update_status(namespace, name, status)

    def _run_pod(self, pod: Obj) -> None:
        namespace, name = self._key(pod)
        containers = pod["spec"]["containers"]
        if self.unschedulable is not None and self.unschedulable(pod):
            self._status(
                pod,
                conditions=[
                    {
                        "type": "PodScheduled",
                        "status": "False",
                        "reason": "Unschedulable",
                        "message": "0/3 nodes are available: 3 Insufficient cpu.",
                    }
                ],
            )
            return
        waiting = [self._waiting(c, "ContainerCreating") for c in containers]
        self._status(pod, conditions=[_condition("PodScheduled")], containerStatuses=waiting)
        missing = [c for c in containers if self.pull_fails and self.pull_fails(pod, c["image"])]
        if missing:
            for reason in ("ErrImagePull", "ImagePullBackOff"):
                time.sleep(0.05)
                self._status(
                    pod,
                    containerStatuses=[
                        self._waiting(c, reason, f'Back-off pulling image "{c["image"]}"')
                        if c in missing
                        else self._waiting(c, "ContainerCreating")
                        for c in containers
                    ],
                )
            return
        while self.hold is not None and self.hold(pod) and (namespace, name) not in self._deleted:
            self._released.wait(0.05)
        started = self._start(pod)
        if started is None:
            return
        self.started_pods.append((namespace, name))
        self._status(
            pod,
            phase="Running",
            podIP=self._addresses[namespace][0],
            conditions=[_condition("PodScheduled"), _condition("Ready")],
            containerStatuses=[self._running_status(c, pod) for c in started],
        )
        finished: dict[str, dict[str, Any]] = {}
        while len(finished) < len(started):
            ended = [c for c in started if c.name not in finished and c.popen.poll() is not None]
            if not ended:
                time.sleep(POLL_SECONDS)
                continue
            for container in ended:
                if container.reader is not None:
                    container.reader.join()
                finished[container.name] = _terminated(
                    container.popen.returncode, container.started
                )
            self._status(
                pod,
                containerStatuses=[
                    {**self._running_status(c, pod), "state": {"terminated": finished[c.name]}}
                    if c.name in finished
                    else self._running_status(c, pod)
                    for c in started
                ],
            )
        failed = any(t["exitCode"] != 0 for t in finished.values())
        self._status(pod, phase="Failed" if failed else "Succeeded")

    def _waiting(self, container: Obj, reason: str, message: str = "") -> Obj:
        waiting: Obj = {"reason": reason}
        if message:
            waiting["message"] = message
        return {
            "name": container["name"],
            "image": container["image"],
            "imageID": "",
            "ready": False,
            "restartCount": 0,
            "state": {"waiting": waiting},
        }

    def _running_status(self, container: _Container, pod: Obj) -> Obj:
        image = next(c["image"] for c in pod["spec"]["containers"] if c["name"] == container.name)
        return {
            "name": container.name,
            "image": image,
            "imageID": f"docker://{image}",
            "ready": True,
            "restartCount": 0,
            "started": True,
            "state": {"running": {"startedAt": container.started}},
        }

    # ---- processes -------------------------------------------------------------------
    def _start(self, pod: Obj) -> list[_Container] | None:
        namespace, name = self._key(pod)
        objects = [
            *self.cluster.list("configmaps", namespace),
            *self.cluster.list("secrets", namespace),
            *self.cluster.list("services", namespace),
        ]
        with self._lock:
            if (namespace, name) in self._deleted:
                return None
            if namespace not in self._addresses:
                ports = declared_ports([*objects, pod])
                self._addresses[namespace] = (allocate_address(namespace, ports), 0)
            address, users = self._addresses[namespace]
            self._addresses[namespace] = (address, users + 1)
        workdir = self.workdir / namespace
        context = GameContext(job_name=namespace, namespace=namespace)
        try:
            if _PLAN_WRITES_FILES:  # volume files (Secrets, ConfigMaps) go below the workdir
                plan = plan_game([*objects, pod], context, address, workdir=workdir)
            else:
                plan = plan_game([*objects, pod], context, address)
        except Exception as error:
            self._status(
                pod,
                containerStatuses=[
                    self._waiting(c, "CreateContainerConfigError", str(error))
                    for c in pod["spec"]["containers"]
                ],
            )
            return None
        folder = workdir / name
        folder.mkdir(parents=True, exist_ok=True)
        started: list[_Container] = []
        for container in plan.containers:
            _write_volumes(workdir, container)
            path = folder / f"{container.container}.log"
            popen = subprocess.Popen(
                container.argv,
                env=container.env,
                cwd=folder,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                preexec_fn=lifeline.parent_death_hook(),  # gone with the test process
            )
            running = _Container(container.container, popen, path)
            running.reader = threading.Thread(
                target=_copy_with_timestamps, args=(popen.stdout, path), daemon=True
            )
            running.reader.start()
            started.append(running)
        with self._lock:
            self._running[(namespace, name)] = started
            deleted = (namespace, name) in self._deleted
        if deleted:
            self._stop(started)
        return started

    def read_log(self, namespace: str, pod: str, container: str) -> str | None:
        path = self.workdir / namespace / pod / f"{container}.log"
        try:
            return path.read_text(encoding="utf-8", errors="replace")
        except FileNotFoundError:
            return None

    def _delete(self, pod: Obj) -> None:
        key = self._key(pod)
        with self._lock:
            self._deleted.add(key)
            containers = self._running.pop(key, [])
        self._stop(containers)
        if containers:
            self._free(key[0])
        self.cluster.remove_pod(*key)

    def _free(self, namespace: str) -> None:
        with self._lock:
            address, users = self._addresses.get(namespace, ("", 0))
            if users <= 1:
                self._addresses.pop(namespace, None)
                if address:
                    release_address(address)
            else:
                self._addresses[namespace] = (address, users - 1)

    def processes(self) -> list[int]:
        """Pids of the containers running now."""
        with self._lock:
            return [
                c.popen.pid
                for containers in self._running.values()
                for c in containers
                if c.popen.poll() is None
            ]

    @staticmethod
    def _stop(containers: list[_Container]) -> None:
        for container in containers:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(container.popen.pid, signal.SIGTERM)
        deadline = time.monotonic() + STOP_SECONDS
        for container in containers:
            try:
                container.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(container.popen.pid, signal.SIGKILL)
                container.popen.wait()


def _write_volumes(workdir: Path, container: Any) -> None:
    """The container's volume files and emptyDirs, where its plan expects them."""
    for scratch in getattr(container, "scratch_dirs", []):
        (workdir / scratch).mkdir(parents=True, exist_ok=True, mode=0o700)
    for local_file in getattr(container, "files", []):
        path = workdir / local_file.relative_path
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, local_file.mode)
        with os.fdopen(descriptor, "wb") as out:
            out.write(local_file.content)


def _copy_with_timestamps(stream: IO[bytes], path: Path) -> None:
    with stream, path.open("ab") as out:
        for line in iter(stream.readline, b""):
            out.write(timestamp().encode() + b" " + line)
            out.flush()


def _condition(kind: str) -> Obj:
    return {"type": kind, "status": "True", "lastTransitionTime": now_rfc3339()}


def _terminated(code: int, started: str) -> Obj:
    if code < 0:
        exit_code = 128 - code
        reason = "Error"
    else:
        exit_code = code
        reason = "Completed" if code == 0 else "Error"
    return {
        "exitCode": exit_code,
        "reason": reason,
        "startedAt": started,
        "finishedAt": now_rfc3339(),
    }
