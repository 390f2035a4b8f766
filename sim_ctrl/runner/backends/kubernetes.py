"""The Kubernetes backend: each game try in a namespace of its own, through the official client.

The only module that imports `kubernetes` (DESIGN "Backends"). `launch`
sweeps namespaces left by earlier tries of the same job (claims that are no
longer running), creates the game's namespace (labelled with job,
tournament, claim token and runner; a leftover of the same name is deleted
first), its NetworkPolicies, the configured image pull secrets, and then
the rendered objects as they are, pods hardened (`kube_objects`). A
watcher thread per game lists the namespace's pods and watches from the
list's resourceVersion, re-listing when the watch ends, drops or answers
410 Gone; `wait` reads its state: the game is over when every sufficient
container has terminated; an image that cannot be pulled, a config error,
an eviction or a pod Unschedulable for longer than `unschedulable_seconds`
raise `TemporaryError` with the reason (the try fails and the job is
retried). A team container's exit is no failure. `teardown` stops the
watcher, keeps every container's log (with timestamps) under `logs_dir`
when logs are retained, and deletes the namespace with foreground
propagation without waiting for it to go. `cleanup` deletes the namespaces
of claims that are no longer running.

Every API call goes through `KubeApi.call`: 429, 5xx and unanswered
requests are retried with exponential backoff and full jitter (honouring
Retry-After); 403 becomes a `PermanentError` naming the verb and resource
the runner's account lacks (`API_PERMISSIONS` is exactly what
manifests/rbac.yaml grants). Configuration: in-cluster when run in a pod
without a kubeconfig, else the kubeconfig (`KUBECONFIG`) and its context
(`--kube-context`).

Created by `sim_ctrl.cli.run` (`--backend kubernetes`), one per worker
thread; tested against the fake API server in tests/fake_kube.
"""

from __future__ import annotations

import json
import logging
import os
import random
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import kubernetes
import urllib3

from sim_ctrl.config import (
    KUBE_API_ATTEMPTS,
    KUBE_BACKOFF_MAX_SECONDS,
    KUBE_BACKOFF_SECONDS,
    KUBE_NAMESPACE_GONE_SECONDS,
    KUBE_REQUEST_TIMEOUT_SECONDS,
    KUBE_UNSCHEDULABLE_SECONDS,
    KUBE_WATCH_SECONDS,
)
from sim_ctrl.errors import PermanentError, TemporaryError
from sim_ctrl.runner.backends import kube_objects as objs
from sim_ctrl.runner.backends import pods
from sim_ctrl.runner.backends.base import (
    Backend,
    GameContext,
    Handle,
    Manifest,
    WaitOutcome,
)

log = logging.getLogger(__name__)

API_PERMISSIONS: dict[str, tuple[str, ...]] = {
    "namespaces": ("create", "delete", "get", "list"),
    "pods": ("create", "deletecollection", "list", "watch"),
    "pods/log": ("get",),
    "services": ("create",),
    "configmaps": ("create",),
    "secrets": ("create", "get"),
    "networkpolicies": ("create",),
}
"""Every verb this backend uses, by resource: manifests/rbac.yaml grants exactly these
(secrets/get reads the image pull secrets of the runner's namespace)."""
RETRIED_STATUSES = frozenset({429, 500, 502, 503, 504})
IN_CLUSTER_NAMESPACE_FILE = Path("/var/run/secrets/kubernetes.io/serviceaccount/namespace")
WAIT_POLL_SECONDS = 0.5
"""Longest sleep of `wait` without a pod event (to notice an Unschedulable grace running out)."""
CREATE_ORDER = ("ConfigMap", "Secret", "Service", "Pod")
"""Objects a pod refers to exist before it."""


@dataclass(frozen=True)
class KubeSettings:
    """How the backend reaches the cluster and how patient it is (wall seconds)."""

    context: str | None = None
    """The kubeconfig context; None: the current one."""
    kubeconfig: str | None = None
    """The kubeconfig file; None: KUBECONFIG, else ~/.kube/config."""
    in_cluster: bool | None = None
    """None: in-cluster config when running in a pod and no kubeconfig is named."""
    pull_secrets: tuple[str, ...] = ()
    """Image pull Secrets of `pull_secrets_namespace` copied into every game namespace."""
    pull_secrets_namespace: str | None = None
    """None: the runner's own namespace (in-cluster), else the context's, else default."""
    unschedulable_seconds: float = KUBE_UNSCHEDULABLE_SECONDS
    watch_seconds: int = KUBE_WATCH_SECONDS
    request_timeout: float = KUBE_REQUEST_TIMEOUT_SECONDS
    api_attempts: int = KUBE_API_ATTEMPTS
    backoff_seconds: float = KUBE_BACKOFF_SECONDS
    backoff_max_seconds: float = KUBE_BACKOFF_MAX_SECONDS
    namespace_gone_seconds: float = KUBE_NAMESPACE_GONE_SECONDS


class ApiStatusError(TemporaryError):
    """The API answered with a status the caller may handle (404, 409, ...)."""

    def __init__(self, message: str, status: int) -> None:
        super().__init__(message)
        self.status = status


class ForbiddenError(PermanentError):
    """403: the runner's account may not do this; the message names verb and resource."""


# ---- the client --------------------------------------------------------------------
class KubeApi:
    """The official client behind retries and error translation; counts calls by verb."""

    def __init__(self, settings: KubeSettings) -> None:
        self.settings = settings
        self.configuration, self.default_namespace = _load_configuration(settings)
        self.client = kubernetes.client.ApiClient(self.configuration)
        self.core = kubernetes.client.CoreV1Api(self.client)
        self.networking = kubernetes.client.NetworkingV1Api(self.client)
        self.calls: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._random = random.Random()

    def count(self, verb: str, resource: str) -> None:
        with self._lock:
            self.calls[f"{verb} {resource}"] += 1

    def call(
        self,
        verb: str,
        resource: str,
        namespace: str | None,
        function: Callable[..., Any],
        *args: Any,
        **kwargs: Any,
    ) -> Any:
        """`function(*args, **kwargs)`, retried on 429/5xx/no answer.

        Raises:
            ForbiddenError: 403.
            PermanentError: 400/401/422 (bad credentials, an object the API refuses).
            ApiStatusError: any other error status (404, 409, ...), or retries used up.
            TemporaryError: no answer after the retries.
        """
        where = f" in namespace {namespace}" if namespace else ""
        kwargs.setdefault("_request_timeout", self.settings.request_timeout)
        attempts = max(1, self.settings.api_attempts)
        for attempt in range(1, attempts + 1):
            self.count(verb, resource)
            try:
                return function(*args, **kwargs)
            except kubernetes.client.ApiException as error:
                status = int(error.status or 0)
                if status in RETRIED_STATUSES and attempt < attempts:
                    self._back_off(attempt, error, f"{verb} {resource}{where}: {status}")
                    continue
                raise _translate(error, verb, resource, where) from error
            except (urllib3.exceptions.HTTPError, OSError) as error:
                if attempt < attempts:
                    self._back_off(attempt, None, f"{verb} {resource}{where}: {error}")
                    continue
                raise TemporaryError(
                    f"the Kubernetes API did not answer {verb} {resource}{where} "
                    f"after {attempts} tries: {error}"
                ) from error
        raise AssertionError("unreachable")

    def json(
        self,
        verb: str,
        resource: str,
        namespace: str | None,
        function: Callable[..., Any],
        *args: Any,
        **kwargs: Any,
    ) -> Any:
        """`call` returning the response body as plain JSON (no model classes)."""
        response = self.call(
            verb, resource, namespace, function, *args, _preload_content=False, **kwargs
        )
        try:
            return json.loads(response.data or b"null")
        finally:
            response.release_conn()

    def text(
        self,
        verb: str,
        resource: str,
        namespace: str,
        function: Callable[..., Any],
        *args: Any,
        **kwargs: Any,
    ) -> str:
        response = self.call(
            verb, resource, namespace, function, *args, _preload_content=False, **kwargs
        )
        try:
            return bytes(response.data or b"").decode("utf-8", "replace")
        finally:
            response.release_conn()

    def _back_off(
        self, attempt: int, error: kubernetes.client.ApiException | None, what: str
    ) -> None:
        ceiling = min(
            self.settings.backoff_max_seconds, self.settings.backoff_seconds * 2 ** (attempt - 1)
        )
        with self._lock:
            delay = self._random.uniform(0, ceiling)
        retry_after = (error.headers or {}).get("Retry-After") if error is not None else None
        if retry_after and str(retry_after).isdigit():
            delay = max(delay, min(float(retry_after), self.settings.backoff_max_seconds))
        log.info("Kubernetes API: %s; retrying in %.2f s (try %d)", what, delay, attempt + 1)
        time.sleep(delay)

    def close(self) -> None:
        self.client.close()


def _translate(
    error: kubernetes.client.ApiException, verb: str, resource: str, where: str
) -> Exception:
    status = int(error.status or 0)
    message = _status_message(error)
    if status == 403:
        return ForbiddenError(
            f"the Kubernetes API forbids {verb} on {resource}{where} (403): grant the "
            f"runner's account '{verb}' on '{resource}' (manifests/rbac.yaml has the role); "
            f"{message}"
        )
    if status == 401:
        return PermanentError(
            f"the Kubernetes API rejected the credentials (401) for {verb} {resource}: "
            "check KUBECONFIG / --kube-context"
        )
    if status in (400, 422):
        return PermanentError(
            f"the Kubernetes API refused {verb} {resource}{where} ({status}): {message}: "
            "fix the template"
        )
    return ApiStatusError(f"{verb} {resource}{where}: {status} {message}", status)


def _status_message(error: kubernetes.client.ApiException) -> str:
    try:
        body = json.loads(error.body or "{}")
    except (TypeError, ValueError):
        return str(error.reason or "")
    return str(body.get("message") or error.reason or "") if isinstance(body, dict) else ""


def _load_configuration(settings: KubeSettings) -> tuple[Any, str]:
    """The client configuration and the namespace the runner lives in."""
    configuration = kubernetes.client.Configuration()
    named = settings.kubeconfig or settings.context or os.environ.get("KUBECONFIG")
    in_cluster = settings.in_cluster
    if in_cluster is None:
        in_cluster = not named and "KUBERNETES_SERVICE_HOST" in os.environ
    try:
        if in_cluster:
            kubernetes.config.load_incluster_config(client_configuration=configuration)
            namespace = IN_CLUSTER_NAMESPACE_FILE.read_text().strip() or "default"
        else:
            kubernetes.config.load_kube_config(
                config_file=settings.kubeconfig,
                context=settings.context,
                client_configuration=configuration,
                persist_config=False,
            )
            _, active = kubernetes.config.list_kube_config_contexts(settings.kubeconfig)
            if settings.context:
                contexts, _ = kubernetes.config.list_kube_config_contexts(settings.kubeconfig)
                active = next((c for c in contexts if c.get("name") == settings.context), active)
            namespace = str(((active or {}).get("context") or {}).get("namespace") or "default")
    except (kubernetes.config.ConfigException, OSError) as error:
        raise PermanentError(
            f"no Kubernetes configuration: {error}; set KUBECONFIG (and --kube-context) "
            "or run inside the cluster"
        ) from error
    return configuration, namespace


# ---- watching a game's pods -----------------------------------------------------------
class _PodWatcher(threading.Thread):
    """Keeps `pods` (name -> the pod as the API last reported it) of one namespace current."""

    def __init__(self, api: KubeApi, namespace: str) -> None:
        super().__init__(name=f"watch {namespace}", daemon=True)
        self.api = api
        self.namespace = namespace
        self.pods: dict[str, Manifest] = {}
        self.synced = False
        self.error: Exception | None = None
        self.lists = 0
        self.changed = threading.Condition()
        self._stopped = threading.Event()
        self._watch: Any = None

    def run(self) -> None:
        failures = 0
        while not self._stopped.is_set():
            try:
                version = self._list()
                failures = 0
                self._follow(version)
            except PermanentError as error:
                with self.changed:
                    self.error = error
                    self.changed.notify_all()
                return
            except Exception as error:  # a watch that dropped, 410 Gone, an API hiccup
                if self._stopped.is_set():
                    return
                failures += 1
                log.info("%s: pod watch ended (%s); re-listing", self.namespace, error)
                if failures >= self.api.settings.api_attempts:
                    with self.changed:
                        self.error = TemporaryError(
                            f"cannot watch the pods of {self.namespace}: {error}"
                        )
                        self.changed.notify_all()
                    return
                self._stopped.wait(min(1.0, self.api.settings.backoff_seconds * failures))

    def _list(self) -> str:
        listing = self.api.json(
            "list", "pods", self.namespace, self.api.core.list_namespaced_pod, self.namespace
        )
        with self.changed:
            self.pods = {p["metadata"]["name"]: p for p in listing.get("items") or []}
            self.synced = True
            self.lists += 1
            self.changed.notify_all()
        return str(listing["metadata"]["resourceVersion"])

    def _follow(self, version: str) -> None:
        settings = self.api.settings
        self._watch = kubernetes.watch.Watch()
        self.api.count("watch", "pods")
        stream = self._watch.stream(
            self.api.core.list_namespaced_pod,
            self.namespace,
            resource_version=version,
            timeout_seconds=settings.watch_seconds,
            _request_timeout=(
                settings.request_timeout,
                settings.watch_seconds + settings.request_timeout,
            ),
        )
        for event in stream:
            if self._stopped.is_set():
                break
            pod = event["raw_object"]
            name = pod["metadata"]["name"]
            with self.changed:
                if event["type"] == "DELETED":
                    self.pods.pop(name, None)
                else:
                    self.pods[name] = pod
                self.changed.notify_all()
        # The watch ended (its timeout, or the server closed it): list again.

    def stop(self) -> None:
        self._stopped.set()
        if self._watch is not None:
            self._watch.stop()
        if self.is_alive() and self is not threading.current_thread():
            self.join(timeout=self.api.settings.request_timeout)


# ---- the backend ---------------------------------------------------------------------
@dataclass(eq=False)
class KubeHandle(Handle):
    context: GameContext
    pods: list[Manifest]
    """The pods as created (spec order: the order of the outcomes)."""
    watcher: _PodWatcher
    unschedulable_since: dict[str, float] = field(default_factory=dict)
    logs: dict[str, str] = field(default_factory=dict)
    """Final logs (with timestamps) of terminated containers, by pod/container."""
    torn_down: bool = False


class KubernetesBackend(Backend):
    """Runs each game try in its own namespace (see the module docstring).

    Args:
        logs_dir: keep each game's logs in `<logs_dir>/<namespace>/<pod>/<container>.log`
            (with timestamps); None: logs are read only for the report.
        settings: the cluster connection and timeouts.
    """

    name = "kubernetes"

    def __init__(self, logs_dir: Path | None = None, settings: KubeSettings | None = None):
        self.logs_dir = logs_dir
        self.settings = settings or KubeSettings()
        self.api = KubeApi(self.settings)
        self._pull_secrets: list[Manifest] | None = None

    # ---- launch ------------------------------------------------------------------
    def launch(self, objects: list[Manifest], context: GameContext) -> KubeHandle:
        """Create the game's namespace and objects and start watching its pods.

        Raises:
            PermanentError: an object kind this backend does not create, a
                missing pull secret, a 403, an object the API refuses.
            TemporaryError: the API did not answer, or a leftover namespace
                of the same name did not go away.
        """
        unsupported = sorted({str(o.get("kind")) for o in objects} - set(CREATE_ORDER))
        if unsupported:
            raise PermanentError(
                f"the game has {', '.join(unsupported)} objects; the kubernetes backend creates "
                f"only {', '.join(CREATE_ORDER)} (fix the template)"
            )
        job = objs.job_label(objects, context)
        pull_secrets = self._read_pull_secrets()
        self._sweep_earlier_tries(job, context)
        self._create_namespace(context, job)
        namespace = context.namespace
        created_pods: list[Manifest] = []
        try:
            for policy in objs.network_policies(objects, namespace):
                self._create("networkpolicies", namespace, policy)
            for secret in pull_secrets:
                self._create("secrets", namespace, objs.copied_secret(secret, namespace))
            names = [str(s["metadata"]["name"]) for s in pull_secrets]
            for kind in CREATE_ORDER:
                for obj in objects:
                    if obj.get("kind") != kind:
                        continue
                    body = dict(obj, metadata={**obj.get("metadata", {}), "namespace": namespace})
                    if kind == "Pod":
                        body = objs.harden_pod(body, names)
                        created_pods.append(body)
                    self._create(_RESOURCES[kind], namespace, body)
            watcher = _PodWatcher(self.api, namespace)
            watcher.start()
        except BaseException:
            self._delete_namespace(namespace)
            raise
        log.info("%s: created %d objects, %d pods", namespace, len(objects), len(created_pods))
        return KubeHandle(context, created_pods, watcher)

    def _create(self, resource: str, namespace: str, body: Manifest) -> None:
        creators: dict[str, Callable[..., Any]] = {
            "pods": self.api.core.create_namespaced_pod,
            "services": self.api.core.create_namespaced_service,
            "configmaps": self.api.core.create_namespaced_config_map,
            "secrets": self.api.core.create_namespaced_secret,
            "networkpolicies": self.api.networking.create_namespaced_network_policy,
        }
        try:
            self.api.json("create", resource, namespace, creators[resource], namespace, body)
        except ApiStatusError as error:
            if error.status != 409:
                raise
            # A retried create whose first answer was lost: the object is ours.
            log.info("%s: %s %s already exists", namespace, resource, body["metadata"]["name"])

    def _create_namespace(self, context: GameContext, job: str) -> None:
        body = objs.game_namespace_object(context, job)
        deadline = time.monotonic() + self.settings.namespace_gone_seconds
        while True:
            try:
                self.api.json("create", "namespaces", None, self.api.core.create_namespace, body)
                return
            except ApiStatusError as error:
                if error.status != 409:
                    raise
            existing = self._read_namespace(context.namespace)
            if existing is None:
                continue  # gone in between
            labels = existing["metadata"].get("labels") or {}
            if labels.get(objs.LABEL_CLAIM) == objs.label_safe(context.claim):
                return  # our own create, answered late
            if (existing.get("status") or {}).get("phase") != "Terminating":
                log.warning(
                    "%s: a namespace of that name is left from claim %s; deleting it",
                    context.namespace,
                    labels.get(objs.LABEL_CLAIM, "?"),
                )
                self._delete_namespace(context.namespace)
            if time.monotonic() >= deadline:
                raise TemporaryError(
                    f"namespace {context.namespace} is left from an earlier claim and did not "
                    f"go away within {self.settings.namespace_gone_seconds:g} s"
                )
            time.sleep(min(1.0, self.settings.backoff_seconds))

    def _read_namespace(self, name: str) -> Manifest | None:
        try:
            return dict(
                self.api.json("get", "namespaces", None, self.api.core.read_namespace, name)
            )
        except ApiStatusError as error:
            if error.status == 404:
                return None
            raise

    def _sweep_earlier_tries(self, job: str, context: GameContext) -> None:
        """Delete namespaces of this job's earlier claims (a runner died mid-game)."""
        selector = f"{objs.LABEL_MANAGED}={objs.MANAGED_BY},{objs.LABEL_JOB}={job}"
        mine = objs.label_safe(context.claim)
        for namespace in self._namespaces(selector):
            labels = namespace["metadata"].get("labels") or {}
            name = namespace["metadata"]["name"]
            if labels.get(objs.LABEL_CLAIM) != mine and name != context.namespace:
                log.info(
                    "%s: deleting the namespace of an earlier try (%s)", context.namespace, name
                )
                self._delete_namespace(name)

    def _namespaces(self, selector: str) -> list[Manifest]:
        listing = self.api.json(
            "list", "namespaces", None, self.api.core.list_namespace, label_selector=selector
        )
        return [
            n
            for n in listing.get("items") or []
            if (n.get("status") or {}).get("phase") != "Terminating"
        ]

    def _read_pull_secrets(self) -> list[Manifest]:
        if self._pull_secrets is None:
            source = self.settings.pull_secrets_namespace or self.api.default_namespace
            secrets = []
            for name in self.settings.pull_secrets:
                try:
                    secrets.append(
                        self.api.json(
                            "get",
                            "secrets",
                            source,
                            self.api.core.read_namespaced_secret,
                            name,
                            source,
                        )
                    )
                except ApiStatusError as error:
                    if error.status != 404:
                        raise
                    raise PermanentError(
                        f"image pull secret {name} is not in namespace {source}: create it "
                        "(kubectl create secret docker-registry) or drop it from "
                        "--image-pull-secret"
                    ) from error
            self._pull_secrets = secrets
        return self._pull_secrets

    # ---- wait ----------------------------------------------------------------------
    def wait(self, handle: Handle, sufficient_containers: list[str], timeout: float) -> WaitOutcome:
        """Until every sufficient container terminated (all if none are named), or `timeout`.

        Raises:
            PermanentError: a sufficient container names no container of the game;
                the pods cannot be watched (403).
            TemporaryError: an infrastructure failure (the reason says which).
        """
        kube = self._own(handle)
        watcher = kube.watcher
        deadline = time.monotonic() + max(0.0, timeout)
        with watcher.changed:
            while True:
                if watcher.error is not None:
                    raise watcher.error
                outcomes = objs.container_outcomes(kube.pods, watcher.pods)
                targets = pods.match_sufficient(
                    outcomes, sufficient_containers, lambda o: (o.key, o.container)
                )
                if watcher.synced:
                    self._check_failures(kube, watcher.pods)
                finished = watcher.synced and all(o.state == "terminated" for o in targets)
                now = time.monotonic()
                if finished or now >= deadline:
                    return WaitOutcome(finished, not finished, outcomes)
                watcher.changed.wait(min(WAIT_POLL_SECONDS, deadline - now))

    def _check_failures(self, handle: KubeHandle, live: dict[str, Manifest]) -> None:
        now = time.monotonic()
        for pod in handle.pods:
            name = pod["metadata"]["name"]
            current = live.get(name)
            if current is None:
                raise TemporaryError(
                    f"the game's infrastructure failed: pod {name} was deleted while the game ran"
                )
            failure = objs.infrastructure_failure(current)
            if failure:
                raise TemporaryError(f"the game's infrastructure failed: {failure}")
            message = objs.unschedulable_message(current)
            if message is None:
                handle.unschedulable_since.pop(name, None)
                continue
            since = handle.unschedulable_since.setdefault(name, now)
            if now - since >= self.settings.unschedulable_seconds:
                raise TemporaryError(
                    f"the game's infrastructure failed: pod {name} was Unschedulable for "
                    f"{now - since:.0f} s: {message}"
                )

    # ---- logs and teardown --------------------------------------------------------
    def logs(self, handle: Handle, pod: str, container: str) -> str:
        """The container's output so far, without the timestamps."""
        return _strip_timestamps(self._timestamped_logs(self._own(handle), pod, container))

    def _timestamped_logs(self, handle: KubeHandle, pod: str, container: str) -> str:
        key = f"{pod}/{container}"
        if key in handle.logs:
            return handle.logs[key]
        namespace = handle.context.namespace
        try:
            text = self.api.text(
                "get",
                "pods/log",
                namespace,
                self.api.core.read_namespaced_pod_log,
                pod,
                namespace,
                container=container,
                timestamps=True,
            )
        except ApiStatusError as error:
            if error.status in (400, 404):  # not started yet, or gone
                return ""
            raise
        with handle.watcher.changed:
            outcomes = objs.container_outcomes(handle.pods, handle.watcher.pods)
        if any(o.key == key and o.state == "terminated" for o in outcomes):
            handle.logs[key] = text  # final: no need to ask again
        return text

    def teardown(self, handle: Handle) -> None:
        """Keep the logs if asked, delete the game's pods at once (one deletecollection,
        grace 0: their cores are free without waiting for the namespace controller),
        then the namespace (not waiting for it to go).

        Never raises; safe to call twice.
        """
        kube = self._own(handle)
        if kube.torn_down:
            return
        kube.torn_down = True
        kube.watcher.stop()
        if self.logs_dir is not None:
            self._retain_logs(kube)
        self._delete_pods(kube.context.namespace)
        self._delete_namespace(kube.context.namespace)

    def _retain_logs(self, handle: KubeHandle) -> None:
        folder = self.logs_dir / handle.context.namespace if self.logs_dir else None
        if folder is None:
            return
        again = 1
        while folder.exists():  # a job requeued with fresh tries plays under the same namespace
            again += 1
            folder = folder.with_name(f"{handle.context.namespace}.{again}")
        for pod in handle.pods:
            for container in pod["spec"].get("containers") or []:
                name = f"{pod['metadata']['name']}/{container['name']}"
                try:
                    text = self._timestamped_logs(
                        handle, pod["metadata"]["name"], container["name"]
                    )
                except Exception as error:
                    log.warning("%s: no logs of %s: %s", handle.context.namespace, name, error)
                    text = f"(no logs: {error})\n"
                path = folder / f"{name}.log"
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(text, encoding="utf-8")

    def _delete_pods(self, namespace: str) -> None:
        """Delete every pod of the namespace in one request, without a grace period."""
        try:
            self.api.json(
                "deletecollection",
                "pods",
                namespace,
                self.api.core.delete_collection_namespaced_pod,
                namespace,
                grace_period_seconds=0,
                propagation_policy="Background",
            )
        except ApiStatusError as error:
            if error.status != 404:  # the namespace is gone already
                log.error("cannot delete the pods of namespace %s: %s", namespace, error)
        except Exception as error:
            log.error("cannot delete the pods of namespace %s: %s", namespace, error)

    def _delete_namespace(self, name: str) -> None:
        try:
            self.api.json(
                "delete",
                "namespaces",
                None,
                self.api.core.delete_namespace,
                name,
                propagation_policy="Foreground",
            )
        except ApiStatusError as error:
            if error.status not in (404, 409):  # gone, or already being deleted
                log.error("cannot delete namespace %s: %s", name, error)
        except Exception as error:
            log.error("cannot delete namespace %s: %s", name, error)

    # ---- cleanup -------------------------------------------------------------------
    def cleanup(self, store: str, is_live: Callable[[str, str], bool]) -> list[str]:
        """Delete the game namespaces of `store` whose claims are no longer live.

        Args:
            store: the store digest (`GameContext.store`); other stores' games stay.
            is_live: whether a (job name, claim digest) is still current.

        Returns:
            One line per namespace whose deletion was requested.
        """
        selector = f"{objs.LABEL_MANAGED}={objs.MANAGED_BY}"
        if store:
            selector += f",{objs.LABEL_STORE}={objs.label_safe(store)}"
        removed = []
        for namespace in self._namespaces(selector):
            metadata = namespace["metadata"]
            job = (metadata.get("annotations") or {}).get(objs.ANNOTATION_JOB, "")
            claim = (metadata.get("labels") or {}).get(objs.LABEL_CLAIM, "")
            if not job or not claim or is_live(job, claim):
                continue
            self._delete_pods(metadata["name"])
            self._delete_namespace(metadata["name"])
            removed.append(f"namespace {metadata['name']} (job {job}, claim {claim})")
        return removed

    def close(self) -> None:
        self.api.close()

    @staticmethod
    def _own(handle: Handle) -> KubeHandle:
        if not isinstance(handle, KubeHandle):
            raise TypeError(f"not a kubernetes backend handle: {handle!r}")
        return handle


_RESOURCES = {
    "ConfigMap": "configmaps",
    "Secret": "secrets",
    "Service": "services",
    "Pod": "pods",
}



def _strip_timestamps(text: str) -> str:
    """Drop the RFC 3339 timestamp the API puts before each line with timestamps=true."""
    lines = []
    for line in text.splitlines(keepends=True):
        stamp, sep, rest = line.partition(" ")
        lines.append(rest if sep and stamp[:4].isdigit() and "T" in stamp else line)
    return "".join(lines)
