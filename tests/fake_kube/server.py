"""A fake Kubernetes API server on loopback that the official client talks to unchanged.

No kube-apiserver can run on these machines, and the mock packages lack
namespaces, label selectors and pods/log, so the Kubernetes backend is
tested against this (as kopf tests its API wrapper against a fake HTTP
server). It speaks the REST paths of the core v1 and networking.k8s.io/v1
groups the backend uses: namespaces (deleting one cascades: its pods are
stopped by the fake kubelet, then everything in it goes), Pods, Services,
ConfigMaps, Secrets, NetworkPolicies; create, get, list (label
selectors), delete, deletecollection (pods), watch (newline-delimited JSON
over chunked HTTP, from a resourceVersion; 410 Gone when that version is compacted away), and the
subresources pods/{name}/log (`container`, `timestamps`) and
pods/{name}/status. Every created object is checked with
kubernetes-validate (422 when invalid) and every request is recorded
(`requests`, `calls()`) for the tests and the benchmark.

Faults are injected with `fail` (an error status for the next N matching
requests, e.g. 409, 403, 429, 500), `slow` (a delay), `drop_watch` (the
next watch connection is cut after some events) and `expire_watch` (the
next watch answers 410 Gone).

Used by tests/test_kube_*.py and benchmarks/bench_kube.py together with
`fake_kube.kubelet.FakeKubelet`.
"""

from __future__ import annotations

import contextlib
import copy
import json
import re
import socket
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any
from urllib.parse import parse_qs, urlsplit

from sim_ctrl.config import default_templates_dir
from sim_ctrl.errors import TemplateError
from sim_ctrl.jobs.render import TemplateRenderer

Obj = dict[str, Any]

CORE = {"namespaces", "pods", "services", "configmaps", "secrets"}
NETWORKING = {"networkpolicies"}
KINDS = {
    "namespaces": ("v1", "Namespace"),
    "pods": ("v1", "Pod"),
    "services": ("v1", "Service"),
    "configmaps": ("v1", "ConfigMap"),
    "secrets": ("v1", "Secret"),
    "networkpolicies": ("networking.k8s.io/v1", "NetworkPolicy"),
}
HISTORY = 10_000
"""Watch events kept; a watch from an older resourceVersion gets 410 Gone."""
POD_STOP_SECONDS = 20.0
"""How long a namespace deletion waits for the kubelet to stop its pods."""


def now_rfc3339() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def status_body(code: int, reason: str, message: str) -> Obj:
    return {
        "kind": "Status",
        "apiVersion": "v1",
        "metadata": {},
        "status": "Failure",
        "message": message,
        "reason": reason,
        "code": code,
    }


REASONS = {
    400: "BadRequest",
    403: "Forbidden",
    404: "NotFound",
    409: "AlreadyExists",
    410: "Expired",
    422: "Invalid",
    429: "TooManyRequests",
    500: "InternalError",
    503: "ServiceUnavailable",
}


class ApiError(Exception):
    def __init__(self, code: int, message: str, reason: str | None = None) -> None:
        super().__init__(message)
        self.code = code
        self.reason = reason or REASONS.get(code, "Unknown")


@dataclass
class Fault:
    """What the next `times` requests matching verb and resource (and namespace) get."""

    verb: str
    resource: str
    status: int | None = None
    delay: float = 0.0
    times: int | None = 1
    """None: every matching request from now on."""
    namespace: str | None = None
    message: str = "injected fault"

    def matches(self, verb: str, resource: str, namespace: str) -> bool:
        return (
            self.verb in (verb, "*")
            and self.resource in (resource, "*")
            and self.namespace in (None, namespace)
        )


# ---- label selectors --------------------------------------------------------------
_SET = re.compile(r"^\s*([^\s!=]+)\s+(in|notin)\s+\(([^)]*)\)\s*$")


def selector_matches(selector: str, labels: dict[str, str]) -> bool:
    """Kubernetes label selector syntax: =, ==, !=, in (...), notin (...), key, !key."""
    for term in re.split(r",(?![^(]*\))", selector or ""):
        term = term.strip()
        if not term:
            continue
        match = _SET.match(term)
        if match:
            key, operator, values = match.groups()
            allowed = {v.strip() for v in values.split(",")}
            if (labels.get(key) in allowed) != (operator == "in") or (
                operator == "in" and key not in labels
            ):
                return False
        elif "!=" in term:
            key, value = (part.strip() for part in term.split("!=", 1))
            if labels.get(key) == value:
                return False
        elif "=" in term:
            key, value = (part.strip() for part in term.replace("==", "=").split("=", 1))
            if labels.get(key) != value:
                return False
        elif term.startswith("!"):
            if term[1:].strip() in labels:
                return False
        elif term not in labels:
            return False
    return True


# ---- the state ---------------------------------------------------------------------
class FakeCluster:
    """Objects, resourceVersions, watch history, faults and the request log."""

    def __init__(self, *, validate: bool = True) -> None:
        self.validator = TemplateRenderer(default_templates_dir()) if validate else None
        """kubernetes-validate (strict) with the schemas cached, as the renderer uses it."""
        self.created: list[Obj] = []
        """Every object as created (for the tests' own checks)."""
        self.lock = threading.RLock()
        self.changed = threading.Condition(self.lock)
        self.version = 0
        self.objects: dict[tuple[str, str, str], Obj] = {}
        self.history: list[tuple[int, str, str, str, Obj]] = []
        """(resourceVersion, event type, resource, namespace, object)."""
        self.oldest = 0
        """Events at or below this version are compacted away (410 Gone)."""
        self.faults: list[Fault] = []
        self.requests: list[tuple[str, str, str, int]] = []
        """(verb, resource, namespace, status) of every request."""
        self.listeners: list[Callable[[str, Obj], None]] = []
        """The kubelet: called with ("ADDED" | "DELETING", pod) outside the lock."""
        self.log_reader: Callable[[str, str, str], str | None] | None = None
        self.closing = False

    # ---- faults ---------------------------------------------------------------
    def fail(self, verb: str, resource: str, status: int, times: int | None = 1, **kw: Any) -> None:
        with self.lock:
            self.faults.append(Fault(verb, resource, status=status, times=times, **kw))

    def slow(self, verb: str, resource: str, seconds: float, times: int | None = 1) -> None:
        with self.lock:
            self.faults.append(Fault(verb, resource, delay=seconds, times=times))

    def drop_watch(self, times: int = 1, after_events: int = 0) -> None:
        """Cut the next watch connection(s) abruptly after `after_events` events."""
        with self.lock:
            self.faults.append(Fault("drop", "pods", delay=after_events, times=times))

    def expire_watch(self, times: int = 1) -> None:
        """The next watch(es) answer 410 Gone, as after an etcd compaction."""
        with self.lock:
            self.faults.append(Fault("watch", "pods", status=410, times=times))

    def take_fault(self, verb: str, resource: str, namespace: str) -> Fault | None:
        with self.lock:
            for fault in self.faults:
                if fault.matches(verb, resource, namespace):
                    if fault.times is not None:
                        fault.times -= 1
                        if fault.times <= 0:
                            self.faults.remove(fault)
                    return fault
        return None

    def calls(self) -> Counter[str]:
        """Requests by "verb resource"."""
        with self.lock:
            return Counter(f"{verb} {resource}" for verb, resource, _, _ in self.requests)

    def compact(self) -> None:
        """Forget the watch history: older resourceVersions get 410 Gone."""
        with self.lock:
            self.oldest = self.version
            self.history.clear()

    # ---- objects ----------------------------------------------------------------
    def _bump(self, kind: str, resource: str, namespace: str, obj: Obj) -> None:
        self.version += 1
        obj["metadata"]["resourceVersion"] = str(self.version)
        self.history.append((self.version, kind, resource, namespace, copy.deepcopy(obj)))
        if len(self.history) > HISTORY:
            dropped = self.history.pop(0)
            self.oldest = dropped[0]
        self.changed.notify_all()

    def get(self, resource: str, namespace: str, name: str) -> Obj | None:
        with self.lock:
            obj = self.objects.get((resource, namespace, name))
            return copy.deepcopy(obj) if obj is not None else None

    def list(self, resource: str, namespace: str | None, selector: str = "") -> list[Obj]:
        with self.lock:
            return [
                copy.deepcopy(obj)
                for (res, ns, _), obj in sorted(self.objects.items())
                if res == resource
                and (namespace is None or ns == namespace)
                and selector_matches(selector, obj["metadata"].get("labels") or {})
            ]

    def create(self, resource: str, namespace: str, body: Obj) -> Obj:
        api_version, kind = KINDS[resource]
        obj = copy.deepcopy(body)
        obj.setdefault("apiVersion", api_version)
        obj.setdefault("kind", kind)
        as_sent = copy.deepcopy(obj)
        metadata = obj.setdefault("metadata", {})
        name = metadata.get("name")
        if not name:
            raise ApiError(422, f"{kind}: metadata.name: Required value")
        if resource != "namespaces" and metadata.setdefault("namespace", namespace) != namespace:
            raise ApiError(400, "the namespace of the object does not match the URL")
        if self.validator is not None:
            try:
                self.validator.validate([obj])
            except TemplateError as error:
                raise ApiError(422, f"{kind} {name} is invalid: {error}") from error
        with self.lock:
            if resource != "namespaces":
                parent = self.objects.get(("namespaces", "", namespace))
                if parent is None:
                    raise ApiError(404, f'namespaces "{namespace}" not found')
                if parent["status"].get("phase") == "Terminating":
                    raise ApiError(
                        403,
                        f"unable to create new content in namespace {namespace} because it "
                        "is being terminated",
                    )
            key = (resource, "" if resource == "namespaces" else namespace, name)
            if key in self.objects:
                raise ApiError(409, f'{resource} "{name}" already exists')
            metadata["uid"] = str(uuid.uuid4())
            metadata["creationTimestamp"] = now_rfc3339()
            if resource == "namespaces":
                metadata.setdefault("labels", {})["kubernetes.io/metadata.name"] = name
                obj["status"] = {"phase": "Active"}
            elif resource == "pods":
                obj["status"] = {"phase": "Pending", "conditions": [], "qosClass": "Burstable"}
            self.objects[key] = obj
            self.created.append(as_sent)
            self._bump("ADDED", resource, key[1], obj)
            created = copy.deepcopy(obj)
        if resource == "pods":
            self._notify("ADDED", created)
        return created

    def update_status(self, namespace: str, name: str, status: Obj, *, merge: bool = True) -> Obj:
        """The kubelet (or PUT/PATCH pods/{name}/status) writes a pod's status."""
        with self.lock:
            obj = self.objects.get(("pods", namespace, name))
            if obj is None:
                raise ApiError(404, f'pods "{name}" not found')
            obj["status"] = {**obj.get("status", {}), **status} if merge else dict(status)
            self._bump("MODIFIED", "pods", namespace, obj)
            return copy.deepcopy(obj)

    def delete(self, resource: str, namespace: str, name: str) -> Obj:
        with self.lock:
            key = (resource, "" if resource == "namespaces" else namespace, name)
            obj = self.objects.get(key)
            if obj is None:
                raise ApiError(404, f'{resource} "{name}" not found')
            if resource == "namespaces":
                if obj["status"].get("phase") != "Terminating":
                    obj["status"]["phase"] = "Terminating"
                    obj["metadata"]["deletionTimestamp"] = now_rfc3339()
                    self._bump("MODIFIED", resource, "", obj)
                    threading.Thread(
                        target=self._finalize_namespace, args=(name,), daemon=True
                    ).start()
                return copy.deepcopy(obj)
            if resource == "pods":
                return self._delete_pod(namespace, name)
            del self.objects[key]
            self._bump("DELETED", resource, namespace, obj)
            return copy.deepcopy(obj)

    def delete_collection(self, resource: str, namespace: str, selector: str = "") -> Obj:
        """DELETE on a namespaced collection: every object matching the selector (pods
        only: what the backend uses), as the API server does, each as by its own delete."""
        if resource != "pods" or not namespace:
            raise ApiError(405, f"deletecollection is not supported on {resource}")
        with self.lock:
            if ("namespaces", "", namespace) not in self.objects:
                raise ApiError(404, f'namespaces "{namespace}" not found')
            names = [
                name
                for (res, ns, name), obj in sorted(self.objects.items())
                if res == "pods"
                and ns == namespace
                and selector_matches(selector, obj["metadata"].get("labels") or {})
            ]
            deleted = [self._delete_pod(namespace, name) for name in names]
        return {
            "apiVersion": "v1",
            "kind": "PodList",
            "metadata": {"resourceVersion": str(self.version)},
            "items": deleted,
        }

    def _delete_pod(self, namespace: str, name: str) -> Obj:
        obj = self.objects[("pods", namespace, name)]
        if "deletionTimestamp" not in obj["metadata"]:
            obj["metadata"]["deletionTimestamp"] = now_rfc3339()
            self._bump("MODIFIED", "pods", namespace, obj)
            deleting = copy.deepcopy(obj)
            if self.listeners:
                threading.Thread(
                    target=self._notify, args=("DELETING", deleting), daemon=True
                ).start()
            else:
                self.remove_pod(namespace, name)
        return copy.deepcopy(obj)

    def remove_pod(self, namespace: str, name: str) -> None:
        """The kubelet has stopped the pod: it goes."""
        with self.lock:
            obj = self.objects.pop(("pods", namespace, name), None)
            if obj is not None:
                self._bump("DELETED", "pods", namespace, obj)

    def _finalize_namespace(self, name: str) -> None:
        with self.lock:
            pods = [n for (res, ns, n) in self.objects if res == "pods" and ns == name]
            for pod in pods:
                self._delete_pod(name, pod)
            deadline = time.monotonic() + POD_STOP_SECONDS
            while any(r == "pods" and ns == name for (r, ns, _) in self.objects):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self.changed.wait(remaining)
            for key in [k for k in self.objects if k[1] == name]:
                obj = self.objects.pop(key)
                self._bump("DELETED", key[0], name, obj)
            namespace = self.objects.pop(("namespaces", "", name), None)
            if namespace is not None:
                self._bump("DELETED", "namespaces", "", namespace)

    def _notify(self, event: str, pod: Obj) -> None:
        for listener in list(self.listeners):
            listener(event, pod)

    def events_after(
        self, version: int, resource: str, namespace: str | None, selector: str
    ) -> list[tuple[int, str, Obj]]:
        with self.lock:
            return [
                (rv, kind, obj)
                for rv, kind, res, ns, obj in self.history
                if rv > version
                and res == resource
                and (namespace is None or ns == namespace)
                and selector_matches(selector, obj["metadata"].get("labels") or {})
            ]


# ---- HTTP ------------------------------------------------------------------------
class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    disable_nagle_algorithm = True
    """As Go's servers: headers and body are two writes, and Nagle's algorithm would hold
    the body back until the client's delayed ACK (40 ms a request)."""
    server: _Server

    def log_message(self, format: str, *args: Any) -> None:  # quiet
        pass

    def do_GET(self) -> None:
        self._handle("GET")

    def do_POST(self) -> None:
        self._handle("POST")

    def do_DELETE(self) -> None:
        self._handle("DELETE")

    def do_PUT(self) -> None:
        self._handle("PUT")

    def do_PATCH(self) -> None:
        self._handle("PATCH")

    # ---- routing ----------------------------------------------------------------
    def _handle(self, method: str) -> None:
        cluster = self.server.cluster
        url = urlsplit(self.path)
        query = {k: v[-1] for k, v in parse_qs(url.query).items()}
        length = int(self.headers.get("Content-Length") or 0)
        raw = self.rfile.read(length) if length else b""
        verb, resource, namespace, name, sub = "?", "?", "", "", ""
        try:
            if method == "GET" and url.path.rstrip("/") in _DISCOVERY:
                self._record("get", "discovery", "", 200)
                self._send_json(200, _DISCOVERY[url.path.rstrip("/")])
                return
            resource, namespace, name, sub = _route(url.path)
            watching = query.get("watch") in ("true", "1")
            verb = _verb(method, bool(name), watching, sub)
            full = f"{resource}/{sub}" if sub == "log" else resource
            fault = cluster.take_fault(verb, full, namespace)
            if fault is not None and fault.delay:
                time.sleep(fault.delay)
            if fault is not None and fault.status:
                if fault.status == 410 and verb == "watch":
                    self._record(verb, full, namespace, 200)
                    self._stream_gone()
                    return
                raise ApiError(fault.status, fault.message)
            if verb == "watch":
                self._record(verb, full, namespace, 200)
                self._watch(resource, namespace or None, query)
                return
            body = json.loads(raw) if raw else {}
            if sub == "log":
                self._record(verb, full, namespace, 200)
                self._send_text(self._logs(namespace, name, query))
                return
            result = self._serve(verb, resource, namespace, name, sub, body, query)
            self._record(verb, full, namespace, 201 if verb == "create" else 200)
            self._send_json(201 if verb == "create" else 200, result)
        except ApiError as error:
            self._record(verb, resource, namespace, error.code)
            self._send_json(error.code, status_body(error.code, error.reason, str(error)))
        except (BrokenPipeError, ConnectionResetError):
            self.close_connection = True

    def _record(self, verb: str, resource: str, namespace: str, status: int) -> None:
        with self.server.cluster.lock:
            self.server.cluster.requests.append((verb, resource, namespace, status))

    def _serve(
        self,
        verb: str,
        resource: str,
        namespace: str,
        name: str,
        sub: str,
        body: Obj,
        query: dict[str, str],
    ) -> Obj:
        cluster = self.server.cluster
        if sub == "status":
            if verb == "get":
                found = cluster.get("pods", namespace, name)
                if found is None:
                    raise ApiError(404, f'pods "{name}" not found')
                return found
            return cluster.update_status(
                namespace, name, body.get("status", {}), merge=verb == "patch"
            )
        if verb == "create":
            return cluster.create(resource, namespace, body)
        if verb == "delete":
            return cluster.delete(resource, namespace, name)
        if verb == "deletecollection":
            return cluster.delete_collection(resource, namespace, query.get("labelSelector", ""))
        if verb == "get":
            found = cluster.get(resource, namespace, name)
            if found is None:
                raise ApiError(404, f'{resource} "{name}" not found')
            return found
        if verb == "list":
            with cluster.lock:
                items = cluster.list(resource, namespace or None, query.get("labelSelector", ""))
                version = cluster.version
            api_version, kind = KINDS[resource]
            return {
                "apiVersion": api_version,
                "kind": f"{kind}List",
                "metadata": {"resourceVersion": str(version)},
                "items": items,
            }
        raise ApiError(405, f"{verb} is not supported on {resource}", "MethodNotAllowed")

    def _logs(self, namespace: str, name: str, query: dict[str, str]) -> str:
        cluster = self.server.cluster
        pod = cluster.get("pods", namespace, name)
        if pod is None:
            raise ApiError(404, f'pods "{name}" not found')
        containers = [c["name"] for c in pod["spec"]["containers"]]
        container = query.get("container") or (containers[0] if len(containers) == 1 else "")
        if container not in containers:
            raise ApiError(
                400,
                f"a container name must be specified for pod {name}, choose one of: {containers}",
            )
        text = cluster.log_reader(namespace, name, container) if cluster.log_reader else None
        if text is None:
            raise ApiError(400, f'container "{container}" in pod "{name}" is waiting to start')
        if query.get("timestamps") not in ("true", "1"):
            text = "".join(line.partition(" ")[2] for line in text.splitlines(keepends=True))
        return text

    # ---- watch --------------------------------------------------------------------
    def _start_stream(self) -> None:
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Transfer-Encoding", "chunked")
        self.end_headers()

    def _chunk(self, data: bytes) -> None:
        self.wfile.write(f"{len(data):x}\r\n".encode() + data + b"\r\n")
        self.wfile.flush()

    def _end_stream(self) -> None:
        self.wfile.write(b"0\r\n\r\n")
        self.wfile.flush()

    def _stream_gone(self) -> None:
        self._start_stream()
        event = {
            "type": "ERROR",
            "object": status_body(410, "Expired", "too old resource version"),
        }
        self._chunk(json.dumps(event).encode() + b"\n")
        self._end_stream()

    def _watch(self, resource: str, namespace: str | None, query: dict[str, str]) -> None:
        cluster = self.server.cluster
        version = int(query.get("resourceVersion") or 0)
        timeout = float(query.get("timeoutSeconds") or 1800)
        selector = query.get("labelSelector", "")
        drop = cluster.take_fault("drop", resource, namespace or "")
        with cluster.lock:
            if version and version < cluster.oldest:
                gone = True
            else:
                gone = False
                version = version or cluster.version
        if gone:
            self._stream_gone()
            return
        self._start_stream()
        deadline = time.monotonic() + timeout
        sent = 0
        while not cluster.closing:
            if drop is not None and sent >= drop.delay:
                # Cut the connection mid-stream: no terminating chunk.
                with contextlib.suppress(OSError):
                    self.connection.shutdown(socket.SHUT_RDWR)
                self.close_connection = True
                return
            events = cluster.events_after(version, resource, namespace, selector)
            for rv, kind, obj in events[: None if drop is None else int(drop.delay) - sent]:
                self._chunk(json.dumps({"type": kind, "object": obj}).encode() + b"\n")
                version = rv
                sent += 1
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            with cluster.lock:
                if cluster.version == version or not cluster.events_after(
                    version, resource, namespace, selector
                ):
                    cluster.changed.wait(min(remaining, 0.5))
        self._end_stream()

    # ---- responses ---------------------------------------------------------------
    def _send_json(self, code: int, body: Obj) -> None:
        data = json.dumps(body).encode()
        self.send_response(code)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def _send_text(self, text: str) -> None:
        data = text.encode()
        self.send_response(200)
        self.send_header("Content-Type", "text/plain")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)


def _resource_list(group_version: str, resources: set[str]) -> Obj:
    entries = []
    for resource in sorted(resources):
        kind = KINDS[resource][1]
        entries.append(
            {
                "name": resource,
                "singularName": kind.lower(),
                "namespaced": resource != "namespaces",
                "kind": kind,
                "verbs": ["create", "delete", "deletecollection", "get", "list", "watch"],
            }
        )
        if resource == "pods":
            for sub in ("log", "status"):
                entries.append(
                    {
                        "name": f"pods/{sub}",
                        "singularName": "",
                        "namespaced": True,
                        "kind": "Pod",
                        "verbs": ["get"],
                    }
                )
    return {"kind": "APIResourceList", "groupVersion": group_version, "resources": entries}


_DISCOVERY: dict[str, Obj] = {
    "/version": {
        "major": "1",
        "minor": "37",
        "gitVersion": "v1.37.0-fake",
        "platform": "linux/amd64",
    },
    "/api": {
        "kind": "APIVersions",
        "versions": ["v1"],
        "serverAddressByClientCIDRs": [{"clientCIDR": "0.0.0.0/0", "serverAddress": "127.0.0.1"}],
    },
    "/apis": {
        "kind": "APIGroupList",
        "apiVersion": "v1",
        "groups": [
            {
                "name": "networking.k8s.io",
                "versions": [{"groupVersion": "networking.k8s.io/v1", "version": "v1"}],
                "preferredVersion": {"groupVersion": "networking.k8s.io/v1", "version": "v1"},
            }
        ],
    },
    "/api/v1": _resource_list("v1", CORE),
    "/apis/networking.k8s.io/v1": _resource_list("networking.k8s.io/v1", NETWORKING),
}
"""What kubectl asks before anything else (so scripts can use it against the fake)."""


def _route(path: str) -> tuple[str, str, str, str]:
    """(resource, namespace, name, subresource) of an API path."""
    parts = [p for p in path.split("/") if p]
    if parts[:2] == ["api", "v1"]:
        rest, group = parts[2:], CORE
    elif parts[:3] == ["apis", "networking.k8s.io", "v1"]:
        rest, group = parts[3:], NETWORKING
    else:
        raise ApiError(404, f"the server could not find the requested resource {path}")
    if rest and rest[0] == "namespaces" and len(rest) <= 2 and "namespaces" in group:
        return "namespaces", "", rest[1] if len(rest) == 2 else "", ""
    if len(rest) >= 3 and rest[0] == "namespaces" and rest[2] in group:
        namespace, resource = rest[1], rest[2]
        name = rest[3] if len(rest) > 3 else ""
        sub = rest[4] if len(rest) > 4 else ""
        if sub and not (resource == "pods" and sub in ("log", "status")):
            raise ApiError(404, f"no subresource {sub} of {resource}")
        return resource, namespace, name, sub
    raise ApiError(404, f"the server could not find the requested resource {path}")


def _verb(method: str, item: bool, watching: bool, sub: str) -> str:
    if method == "GET":
        if item:
            return "get"
        return "watch" if watching else "list"
    if method == "DELETE" and not item:
        return "deletecollection"
    verbs = {"POST": "create", "DELETE": "delete", "PUT": "update", "PATCH": "patch"}
    if method not in verbs or (method == "POST" and item):
        raise ApiError(405, f"{method} is not supported here", "MethodNotAllowed")
    return verbs[method]


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    cluster: FakeCluster


class FakeApiServer:
    """The HTTP server around a `FakeCluster`; a context manager."""

    def __init__(self, cluster: FakeCluster | None = None) -> None:
        self.cluster = cluster or FakeCluster()
        self._server = _Server(("127.0.0.1", 0), _Handler)
        self._server.cluster = self.cluster
        self._thread = threading.Thread(
            target=self._server.serve_forever, name="fake kube-apiserver", daemon=True
        )

    @property
    def url(self) -> str:
        host, port = self._server.server_address[:2]
        return f"http://{host}:{port}"

    def kubeconfig(self, path: Any, context: str = "fake", namespace: str = "sim-ctrl") -> Any:
        """Write a kubeconfig for this server to `path` (a pathlib.Path); return the path."""
        config = {
            "apiVersion": "v1",
            "kind": "Config",
            "clusters": [{"name": "fake", "cluster": {"server": self.url}}],
            "users": [{"name": "runner", "user": {"token": "fake-token"}}],
            "contexts": [
                {
                    "name": context,
                    "context": {"cluster": "fake", "user": "runner", "namespace": namespace},
                }
            ],
            "current-context": context,
        }
        path.write_text(json.dumps(config))
        return path

    def start(self) -> FakeApiServer:
        self._thread.start()
        return self

    def stop(self) -> None:
        with self.cluster.lock:
            self.cluster.closing = True
            self.cluster.changed.notify_all()
        self._server.shutdown()
        self._server.server_close()

    def __enter__(self) -> FakeApiServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
