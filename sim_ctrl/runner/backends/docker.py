"""The Docker backend: a game's pods as containers of a Docker engine.

`run-sim-jobs --backend docker` (DESIGN "Backends"); the only module that
imports the docker SDK. The pod plans come from `backends.pods`; this module
only decides how to start, watch and stop them:

- networks: one per team colour, plus one for the sim pods when a game has
  more than one (or no team pod), all `internal` (no way out of the
  machine). The sim pod (every pod that is not a team's) joins every network
  of its game, a team's pods only their own colour's, so a team reaches the
  refbox and nothing of the other team or of another game (the Docker
  counterpart of a NetworkPolicy). What isolates: the networks' bridges
  have no IP address (`inhibit_ipv4`), so a container's default route leads
  nowhere and the host routes no packet of a game's container to any other
  network. dockerd's own isolation rules (DOCKER-ISOLATION-STAGE-1) are not
  enough alone: dockerd takes the FORWARD chain's jump to them out and puts
  it back each time it creates a network, anyone's, and on a host whose
  FORWARD policy is ACCEPT (dockerd leaves it when IP forwarding was on
  already) packets between networks pass in that gap;
- launch overlaps what the engine lets overlap: the networks at once, then
  each pod on its own (its infra container starts while its containers are
  created); teardown removes every container at once, then the networks
  (each game makes its own: a network's labels are fixed when it is made, so
  a pooled one would still name the game that made it, and `cleanup` or a
  leftover's removal would take it, and its containers, from a later game);
- a pod of several containers is an infra container that holds the pod's
  network namespace, its hostname and, on every network it joins, the
  aliases of every Service whose selector matches it (all DNS forms:
  `refbox`, `refbox.<ns>`, ...); the pod's containers join it with
  `network_mode=container:<infra>`. A pod of one container (whose
  manifest does not read its pod IP) needs none: that container holds the
  network, hostname and aliases itself;
- a container gets its manifest's command, args, env, working dir and
  limits (`nano_cpus`, `mem_limit` without swap); volume files (Secrets)
  are bind-mounted read-only from a folder of the game, one copy per
  container; team containers run as user 10001 with a read-only root
  filesystem (a small tmpfs at /tmp), no capabilities, no new privileges
  and a pids limit;
- a lockstep game's containers get `cpuset_cpus` for the one CPU
  `sim_ctrl.runner.placement` chooses, when the engine has as many CPUs as
  this machine (else, or when it refuses the cpuset, none: said once);
- names are `<namespace>-<store>-<pod>[-<container>]` (networks
  `<namespace>-<store>-<colour>`), `<store>` the first 8 hex digits of the
  store digest, so two job stores with the same tournament names share an
  engine without taking each other's names; everything carries labels: job,
  namespace, claim digest, runner and store (`GameContext`), so `cleanup`
  finds the leftovers of dead claims;
- `wait` polls the game's container states (one list call per poll); a
  container killed for its memory limit is reported with reason OOMKilled;
  `teardown` removes containers and networks (force: a finished game has
  nothing to say on SIGTERM), and keeps the logs under `logs_dir` first
  when asked.

Errors: an unreachable engine is a `TemporaryError` that says how to point
at one (DOCKER_HOST); a missing image a `PermanentError` naming it and
`scripts/build-images`; anything else the engine refuses a `TemporaryError`.

Called by the controller through the `Backend` interface; `image_tag` pins
the sim-ctrl images' `latest` to a content-hash tag (scripts/build-images),
and each launch records the tag as asked for (scripts/build-images prunes
only tags nobody asked for in a day).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import docker
import docker.errors
import requests.exceptions

from sim_ctrl.config import DOCKER_API_TIMEOUT_SECONDS, TEARDOWN_TIMEOUT_SECONDS
from sim_ctrl.errors import PermanentError, TemporaryError
from sim_ctrl.runner import placement
from sim_ctrl.runner.backends import pods
from sim_ctrl.runner.backends.base import (
    Backend,
    ClaimIsLive,
    ContainerOutcome,
    GameContext,
    Handle,
    Manifest,
    WaitOutcome,
)

log = logging.getLogger(__name__)

LABEL = "sim-ctrl"
"""Every object this backend creates has the label sim-ctrl=1 and the ones below."""
LABEL_JOB = "sim-ctrl/job-name"
LABEL_NAMESPACE = "sim-ctrl/namespace"
LABEL_CLAIM = "sim-ctrl/claim"
LABEL_RUNNER = "sim-ctrl/runner"
LABEL_STORE = "sim-ctrl/store"
LABEL_POD = "sim-ctrl/pod"
LABEL_CONTAINER = "sim-ctrl/container"
"""The manifest's container name; the infra container of a pod has none."""
TEAM_USER = "10001:10001"
"""The user a team's containers run as (the templates' securityContext too)."""
TEAM_TMPFS = {"/tmp": "rw,nosuid,nodev,size=64m,mode=1777"}
"""Writable scratch for a team container whose root filesystem is read-only."""
TEAM_PIDS_LIMIT = 512
"""Processes a team container may have (no fork bomb takes the machine)."""
INFRA_COMMAND = ["sleep", "infinity"]
"""What an infra container runs: nothing, it only holds the pod's network namespace."""
INFRA_MEMORY = 32 * 2**20
"""Bytes an infra container may use."""
PARALLEL_CALLS = 8
"""Engine calls of one launch or teardown in flight at once (a game has 3 pods, 7 containers)."""
POLL_SECONDS = 0.05
"""Wall seconds between two looks at the game's container states in `wait`."""
STORE_NAME_CHARS = 8
"""Hex digits of the store digest in object names (the labels carry all of it)."""
NETWORK_OPTIONS = {"com.docker.network.bridge.inhibit_ipv4": "true"}
"""Driver options of a game's networks: no IP address on the bridge (see the docstring)."""
OUT_OF_POOLS = ("non-overlapping IPv4 address pool", "address pools have been fully subnetted")
"""How dockerd says that no default address pool is left (20.10; later engines)."""
MIN_API_VERSION = (1, 41)
"""The engine API the backend needs: Docker Engine 20.10 (bridge option inhibit_ipv4)."""
SIM_IMAGES = frozenset({"sim-ctrl/rcll-sim", "sim-ctrl/agent", "sim-ctrl/controller"})
"""The project's images (scripts/build-images); `image_tag` applies to these only."""


@dataclass
class _Container:
    pod: str
    name: str
    id: str
    team: bool
    outcome: ContainerOutcome | None = None
    """Set once the container has ended (then it never changes)."""

    @property
    def key(self) -> str:
        return f"{self.pod}/{self.name}"


@dataclass(eq=False)
class DockerHandle(Handle):
    context: GameContext
    networks: list[str] = field(default_factory=list)
    infra: dict[str, str] = field(default_factory=dict)
    """Pod name -> its infra container."""
    containers: list[_Container] = field(default_factory=list)
    files_dir: Path | None = None
    torn_down: bool = False
    placement: placement.Placement | None = None
    """The CPUs of the game's containers (`cpuset_cpus`; None: the engine chooses)."""

    def holder(self, pod: str) -> str:
        """The container holding the pod's network: its infra container or its only one."""
        if pod in self.infra:
            return self.infra[pod]
        (only,) = [c.id for c in self.containers if c.pod == pod]
        return only


class DockerBackend(Backend):
    """Runs each pod as containers of a Docker engine (see the module docstring).

    Args:
        base_url: the engine (default: DOCKER_HOST, else the default socket).
        logs_dir: keep each game's container logs in `<logs_dir>/<namespace>/`.
        image_tag: run the sim-ctrl images' `latest` as this tag instead.
        infra_image: the image of the infra containers (needs `sleep`).
        teardown_timeout: wall seconds for removing a game.
        poll_seconds: wall seconds between state polls in `wait`.
        cpu_placement: "auto" (a lockstep game's containers on one CPU, when the
            engine has this machine's CPUs) or "off" (None: `placement.placement_mode()`).
        placer: hands out the CPUs (default: the runner's, shared by its backends).

    Raises:
        ValueError: an unknown `cpu_placement`.
    """

    name = "docker"

    def __init__(
        self,
        base_url: str | None = None,
        *,
        logs_dir: Path | None = None,
        image_tag: str | None = None,
        infra_image: str = "sim-ctrl/rcll-sim:latest",
        teardown_timeout: float = TEARDOWN_TIMEOUT_SECONDS,
        poll_seconds: float = POLL_SECONDS,
        cpu_placement: str | None = None,
        placer: placement.Placer | None = None,
    ):
        self.cpu_placement = placement.placement_mode(cpu_placement)
        self.placer = placer
        self._pinning: bool | None = None
        """Whether the engine takes this runner's cpusets (None: not asked yet)."""
        self.base_url = base_url or os.environ.get("DOCKER_HOST") or "unix:///var/run/docker.sock"
        self.logs_dir = logs_dir
        self.image_tag = image_tag
        self.infra_image = self.image_name(infra_image)
        self.teardown_timeout = teardown_timeout
        self.poll_seconds = poll_seconds
        self._api: docker.APIClient | None = None
        self._lock = threading.Lock()
        self._leftovers = threading.Lock()
        self._known_images: set[str] = set()

    # ---- the interface ------------------------------------------------------------
    def launch(self, objects: list[Manifest], context: GameContext) -> DockerHandle:
        """Create the game's networks, infra containers and containers, and start them.

        Raises:
            PermanentError: see `pods.plan_game`; an image the engine does not have.
            TemporaryError: the engine is unreachable or refused to create something.
        """
        plan = pods.plan_game(objects, context)
        for container in plan.containers:
            self._require_image(self.image_name(container.image), container)
        self._require_image(self.infra_image, None)
        if self.image_tag:
            _asked_for(self.image_tag)
        handle = DockerHandle(context, placement=self._place(plan))
        try:
            self._launch(plan, objects, handle)
        except BaseException:
            self.teardown(handle)
            raise
        log.info(
            "%s: started %d containers in %d pods on %s, %s",
            context.namespace,
            len(handle.containers),
            len(handle.infra),
            ", ".join(handle.networks),
            placement.describe(handle.placement if self._pinning else None),
        )
        return handle

    def wait(self, handle: Handle, sufficient_containers: list[str], timeout: float) -> WaitOutcome:
        """Poll until every sufficient container ended (all containers if none are named).

        Raises:
            PermanentError: a sufficient container names no container of the game.
            TemporaryError: the engine failed.
        """
        own = self._own(handle)
        targets = pods.match_sufficient(
            own.containers, sufficient_containers, lambda c: (c.key, c.name)
        )
        deadline = time.monotonic() + max(0.0, timeout)
        while True:
            self._refresh(own)
            finished = all(c.outcome is not None for c in targets)
            now = time.monotonic()
            if finished or now >= deadline:
                break
            time.sleep(min(self.poll_seconds, deadline - now))
        return WaitOutcome(
            finished=finished,
            timed_out=not finished,
            containers=[
                c.outcome or ContainerOutcome(c.pod, c.name, "running") for c in own.containers
            ],
        )

    def logs(self, handle: Handle, pod: str, container: str) -> str:
        """The container's stdout and stderr so far; "" when it is gone."""
        own = self._own(handle)
        for entry in own.containers:
            if (entry.pod, entry.name) == (pod, container):
                return self._logs(entry.id)
        return ""

    def teardown(self, handle: Handle) -> None:
        """Remove the game's containers, infra containers, networks and files.

        Safe to call twice; never raises for what is already gone (other
        failures are logged: `cleanup` removes what is left).
        """
        own = self._own(handle)
        if own.torn_down:
            return
        own.torn_down = True
        try:
            if self.logs_dir is not None:
                self._keep_logs(own)
            # All at once: a pod's containers die with their infra container anyway.
            self._remove_containers([c.id for c in own.containers] + list(own.infra.values()))
            self._remove_networks(own.networks)
        except TemporaryError as error:
            log.error(
                "%s: teardown incomplete (cleanup removes the rest): %s",
                own.context.namespace,
                error,
            )
        finally:
            if own.files_dir is not None:
                shutil.rmtree(own.files_dir, ignore_errors=True)
            if own.placement is not None:
                self._placer().release(own.placement)
        log.debug("%s: torn down", own.context.namespace)

    def cleanup(self, store: str, is_live: ClaimIsLive) -> list[str]:
        """Remove containers, networks and files of `store`'s games whose claims are dead."""
        api = self._client()
        filters = {"label": [f"{LABEL_STORE}={store}"]}
        with self._errors("list the containers of dead claims"):
            containers = api.containers(all=True, filters=filters)
            networks = api.networks(filters=filters)
        games: dict[tuple[str, str, str], tuple[list[str], list[str]]] = {}
        for entry in containers:
            games.setdefault(_game_key(entry.get("Labels") or {}), ([], []))[0].append(entry["Id"])
        for entry in networks:
            games.setdefault(_game_key(entry.get("Labels") or {}), ([], []))[1].append(entry["Id"])
        removed = []
        for (job_name, claim, namespace), (ids, nets) in sorted(games.items()):
            if not claim or is_live(job_name, claim):
                continue
            self._remove_containers(ids)
            self._remove_networks(nets)
            prefix = object_prefix(GameContext(job_name, namespace, store=store))
            for folder in Path(tempfile.gettempdir()).glob(f"sim-ctrl-docker-{prefix}-*"):
                shutil.rmtree(folder, ignore_errors=True)
            removed.append(
                f"{namespace} ({job_name}): {len(ids)} container(s), {len(nets)} network(s)"
            )
        return removed

    # ---- CPU placement ----------------------------------------------------------
    def _placer(self) -> placement.Placer:
        return self.placer or placement.placer()

    def _place(self, plan: pods.GamePlan) -> placement.Placement | None:
        """The game's CPUs (`placement.place_game`), if the engine can take them."""
        if self.cpu_placement == "off" or not self._engine_takes_cpusets():
            return None
        return placement.place_game(
            self.cpu_placement, [(c.argv, c.env) for c in plan.containers], self._placer()
        )

    def _engine_takes_cpusets(self) -> bool:
        """Whether the engine has the CPUs this runner places on: the same number as this
        machine (a remote engine may have others) and cpusets (asked once per backend)."""
        if self._pinning is None:
            with self._errors("read the engine's CPUs"):
                info = self._client().info()
            engine, ours = info.get("NCPU"), os.cpu_count()
            self._pinning = True
            if engine != ours:
                self._no_pinning(
                    f"the Docker engine at {self.base_url} has {engine} CPUs and this "
                    f"machine {ours} (another machine's engine?)"
                )
            elif not info.get("CPUSet", True):
                self._no_pinning(f"the Docker engine at {self.base_url} has no cpuset cgroup")
        return self._pinning

    def _no_pinning(self, why: str) -> None:
        """Place no more games on this engine; say why (once per reason and runner)."""
        if self._pinning is False:
            return
        self._pinning = False
        with _said_lock:
            if why in _said:
                return
            _said.add(why)
        log.warning("%s: games run without CPU placement", why)

    def _with_cpuset(self, handle: DockerHandle, create: Callable[[dict[str, Any]], Any]) -> Any:
        """`create(host_config_options)` with the game's `cpuset_cpus`; without it if the
        engine refuses the cpuset (then no later game asks for one)."""
        if handle.placement is None or not self._pinning:
            return create({})
        try:
            return create({"cpuset_cpus": handle.placement.cpu_list})
        except TemporaryError as error:
            cause = error.__cause__
            said = str(getattr(cause, "explanation", None) or cause or error)
            if not isinstance(cause, docker.errors.APIError) or not (
                "cpuset" in said.lower() or "requested cpus" in said.lower()
            ):
                raise
            self._no_pinning(
                f"the Docker engine at {self.base_url} refused cpuset "
                f"{handle.placement.cpu_list} ({said})"
            )
            return create({})

    # ---- naming ---------------------------------------------------------------------
    def image_name(self, image: str) -> str:
        """The image to run: the sim-ctrl images' `latest` (or no tag) as `image_tag`."""
        if not self.image_tag or pods.image_repository(image) not in SIM_IMAGES:
            return image
        name, _, tag = image.rpartition(":")
        if "/" in tag or not name:  # no tag: the colon was a registry port, or none at all
            name, tag = image, ""
        return f"{name}:{self.image_tag}" if tag in ("", "latest") else image

    # ---- launching ------------------------------------------------------------------
    def _launch(self, plan: pods.GamePlan, objects: list[Manifest], handle: DockerHandle) -> None:
        """The networks (at once), then each pod on its own: infra container, containers,
        start.

        Every engine call waits on the engine, so independent calls overlap:
        each pod runs its own pipeline (create the infra container; start it
        while its containers are created; start them), so no pod waits for the
        slowest infra container.
        """
        context = handle.context
        labels = _labels(context)
        colors = sorted({p.team_color or "team" for p in plan.pods if p.is_team})
        prefix = object_prefix(context)
        wanted = {color: f"{prefix}-{color}" for color in colors}
        if not wanted or sum(not p.is_team for p in plan.pods) > 1:
            # Sim pods talk among themselves on a network no team joins; a lone sim pod
            # (the usual game) has nobody to talk to there, and the game one network less.
            wanted = {"sim": f"{prefix}-sim", **wanted}
        api = self._client()

        def create_network(network: str) -> str:
            create = functools.partial(
                api.create_network,
                network,
                driver="bridge",
                internal=True,
                options=NETWORK_OPTIONS,
                labels=labels,
                check_duplicate=True,
            )
            try:
                made = self._create_named("network", network, context, create)
            except TemporaryError as error:
                if not any(text in str(error) for text in OUT_OF_POOLS):
                    raise
                raise TemporaryError(
                    f"the Docker engine at {self.base_url} has no address pool left for "
                    f"network {network} (dockerd's default pools hold ~31 networks, a game "
                    "makes one or two): start dockerd with --default-address-pool "
                    "base=10.210.0.0/16,size=24 (as scripts/docker-engine does) or run fewer "
                    "games at once"
                ) from error.__cause__
            with self._lock:
                handle.networks.append(made["Id"])
            return str(made["Id"])

        # Which pods' containers read their pod's IP (fieldRef status.podIP): only
        # those wait for their infra container to be inspected and are planned again.
        asks_ip: set[str] = set()

        def note_ip(pod: str) -> str:
            asks_ip.add(pod)
            return ""

        pods.plan_game(objects, context, pod_ip=note_ip)
        order = {(pod.name, c.name): n for n, (pod, c) in enumerate(_entries(plan))}

        def run_pod(pod: pods.PodPlan) -> None:
            joins = [wanted[pod.team_color or "team"]] if pod.is_team else list(wanted.values())
            aliases = plan.aliases(pod)
            planned = pod
            if len(pod.containers) == 1 and pod.name not in asks_ip:
                # One container: it holds the pod's network itself (no infra container).
                made = [self._create(pod, pod.containers[0], (joins, aliases), labels, handle)]
            elif pod.name in asks_ip:
                infra = self._create_infra(pod, aliases, joins, labels, handle)
                self._start_infra(pod, infra)
                ip = self._ip_of(infra, joins[0])
                replanned = pods.plan_game(objects, context, pod_ip=lambda _pod: ip)
                (planned,) = [p for p in replanned.pods if p.name == pod.name]
                made = [self._create(planned, c, infra, labels, handle) for c in planned.containers]
            else:  # the infra container starts while its pod's containers are created
                infra = self._create_infra(pod, aliases, joins, labels, handle)
                with ThreadPoolExecutor(max_workers=1) as side:
                    started = side.submit(self._start_infra, pod, infra)
                    made = [
                        self._create(planned, c, infra, labels, handle) for c in planned.containers
                    ]
                    started.result()
            with self._lock:
                handle.containers.extend(made)
                handle.containers.sort(key=lambda c: order[(c.pod, c.name)])

            def start(entry: _Container) -> None:
                with self._errors(f"start container {entry.key}"):
                    api.start(entry.id)

            if len(made) == 1:
                start(made[0])
                return
            with ThreadPoolExecutor(max_workers=len(made)) as side:
                for result in [side.submit(start, entry) for entry in made]:
                    result.result()

        with ThreadPoolExecutor(max_workers=PARALLEL_CALLS) as pool:
            for network_done in [pool.submit(create_network, n) for n in wanted.values()]:
                network_done.result()
            for pod_done in [pool.submit(run_pod, pod) for pod in plan.pods]:
                pod_done.result()

    def _create_infra(
        self,
        pod: pods.PodPlan,
        aliases: list[str],
        networks: list[str],
        labels: dict[str, str],
        handle: DockerHandle,
    ) -> str:
        """The pod's infra container, created and connected to its networks (not started)."""
        api = self._client()
        name = f"{object_prefix(handle.context)}-{pod.name}"
        endpoint = api.create_endpoint_config(aliases=aliases or None)

        def create(cpuset: dict[str, Any]) -> Any:
            host_config = api.create_host_config(
                network_mode=networks[0],
                read_only=True,
                cap_drop=["ALL"],
                security_opt=["no-new-privileges"],
                mem_limit=INFRA_MEMORY,
                memswap_limit=INFRA_MEMORY,
                init=True,
                **cpuset,
            )
            return self._create_named(
                "container",
                name,
                handle.context,
                lambda: api.create_container(
                    self.infra_image,
                    command=INFRA_COMMAND,
                    entrypoint=[],
                    name=name,
                    hostname=pod.hostname[:63],
                    user="65534:65534",
                    labels={**labels, LABEL_POD: pod.name},
                    host_config=host_config,
                    networking_config=api.create_networking_config({networks[0]: endpoint}),
                ),
            )

        created = self._with_cpuset(handle, create)
        with self._lock:
            handle.infra[pod.name] = created["Id"]
        with self._errors(f"connect pod {pod.name} to its networks"):
            for network in networks[1:]:
                api.connect_container_to_network(created["Id"], network, aliases=aliases or None)
        return str(created["Id"])

    def _start_infra(self, pod: pods.PodPlan, infra_id: str) -> None:
        with self._errors(f"start the infra container of pod {pod.name}"):
            self._client().start(infra_id)

    def _ip_of(self, container_id: str, network: str) -> str:
        with self._errors("inspect an infra container"):
            info = self._client().inspect_container(container_id)
        return str(
            ((info["NetworkSettings"]["Networks"] or {}).get(network) or {}).get("IPAddress", "")
        )

    def _create(
        self,
        pod: pods.PodPlan,
        container: pods.ContainerPlan,
        network: str | tuple[list[str], list[str]],
        labels: dict[str, str],
        handle: DockerHandle,
    ) -> _Container:
        """Create one container in its pod's infra container's network (`network`: its id),
        or, for a pod of one container, on the pod's networks itself (`network`: the
        networks and the pod's Service aliases), with the pod's hostname."""
        api = self._client()
        binds = self._write_files(pod, container, handle)
        limits: dict[str, Any] = {}
        if container.cpu_limit is not None:
            limits["nano_cpus"] = int(container.cpu_limit * 1e9)
        if container.memory_limit is not None:
            limits["mem_limit"] = container.memory_limit
            limits["memswap_limit"] = container.memory_limit  # no swap beyond the limit
        team = (
            {
                "read_only": True,
                "tmpfs": {
                    **TEAM_TMPFS,
                    **{path: "rw,size=256m" for path in container.scratch_dirs},
                },
                "pids_limit": TEAM_PIDS_LIMIT,
            }
            if pod.is_team
            else {"tmpfs": {path: "rw" for path in container.scratch_dirs} or None}
        )
        own: dict[str, Any] = {}
        if isinstance(network, str):
            mode = f"container:{network}"
        else:
            (mode, *more), aliases = network
            endpoint = api.create_endpoint_config(aliases=aliases or None)
            own = {
                "hostname": pod.hostname[:63],
                "networking_config": api.create_networking_config({mode: endpoint}),
            }
        name = f"{object_prefix(handle.context)}-{pod.name}-{container.name}"

        def create(cpuset: dict[str, Any]) -> Any:
            host_config = api.create_host_config(
                network_mode=mode,
                cap_drop=["ALL"],
                security_opt=["no-new-privileges"],
                binds=binds or None,
                **limits,
                **team,
                **cpuset,
            )
            return self._create_named(
                "container",
                name,
                handle.context,
                lambda: api.create_container(
                    self.image_name(container.image),
                    command=container.args or None,
                    entrypoint=container.command or None,
                    environment=container.env,
                    working_dir=container.working_dir or None,
                    name=name,
                    user=TEAM_USER if pod.is_team else None,
                    labels={**labels, LABEL_POD: pod.name, LABEL_CONTAINER: container.name},
                    host_config=host_config,
                    **own,
                ),
            )

        created = self._with_cpuset(handle, create)
        if not isinstance(network, str):
            with self._errors(f"connect pod {pod.name} to its networks"):
                for extra in more:
                    api.connect_container_to_network(created["Id"], extra, aliases=aliases or None)
        return _Container(pod.name, container.name, str(created["Id"]), pod.is_team)

    def _create_named(
        self, kind: str, name: str, context: GameContext, create: Callable[[], Any]
    ) -> Any:
        """`create()` a network or container called `name`, first removing a dead leftover.

        A name is taken when a runner was killed before it tore its game down
        (names carry the store digest, so another store's games never take
        them, but for a digest prefix shared by chance or an object someone
        else made). A leftover of this store's job is dead (the caller holds
        the job's current claim) and is removed; anything else is a
        `TemporaryError` saying whose it is.
        """
        try:
            with self._errors(f"create {kind} {name}"):
                return create()
        except TemporaryError as error:
            if not isinstance(error.__cause__, docker.errors.APIError) or (
                error.__cause__.status_code != 409
            ):
                raise
        labels, object_id = self._named(kind, name)
        if object_id is None:
            log.info("%s: %s %s was gone again; creating it", context.namespace, kind, name)
        else:
            whose = (
                f"claim {labels.get(LABEL_CLAIM) or '?'} of job {labels.get(LABEL_JOB) or '?'}, "
                f"store {labels.get(LABEL_STORE) or '?'}"
            )
            if labels.get(LABEL) != "1":
                raise TemporaryError(
                    f"{kind} {name} already exists in the Docker engine at {self.base_url} and "
                    f"was not made by sim-ctrl: remove it (docker {kind} rm {name})"
                )
            if labels.get(LABEL_STORE) != context.store or labels.get(LABEL_JOB) != (
                context.job_name
            ):
                raise TemporaryError(
                    f"{kind} {name} already exists in the Docker engine at {self.base_url} and "
                    f"belongs to {whose} (another job store's runner on this engine, maybe still "
                    "playing): run `sim-ctrl cleanup` with that store, or give its runners "
                    "their own engine"
                )
            log.warning(
                "%s: removing the leftover %s %s of the dead %s",
                context.namespace,
                kind,
                name,
                whose,
            )
            with self._leftovers:  # the game's networks and pods are created side by side
                self._remove_leftover(kind, object_id, labels, context)
        with self._errors(f"create {kind} {name}"):
            return create()

    def _remove_leftover(
        self, kind: str, object_id: str, labels: dict[str, str], context: GameContext
    ) -> None:
        """Remove the dead claim's whole game that `object_id` belongs to (at once: its
        networks share containers), or only that object when it carries our own claim."""
        claim = labels.get(LABEL_CLAIM, "")
        if claim == context.claim:
            if kind == "network":
                self._remove_network_and_users(object_id)
            else:
                self._remove_containers([object_id])
            return
        api = self._client()
        filters = {"label": [f"{LABEL_NAMESPACE}={context.namespace}"]}
        with self._errors("list a leftover game"):
            containers = api.containers(all=True, filters=filters)
            networks = api.networks(filters=filters)

        def theirs(entry: dict[str, Any]) -> bool:
            found = entry.get("Labels") or {}
            return bool(
                found.get(LABEL_CLAIM, "") == claim and found.get(LABEL_STORE) == context.store
            )

        self._remove_containers([e["Id"] for e in containers if theirs(e)])
        self._remove_networks([e["Id"] for e in networks if theirs(e)])

    def _named(self, kind: str, name: str) -> tuple[dict[str, str], str | None]:
        """The labels and id of the network or container called exactly `name` (None: gone)."""
        api = self._client()
        with self._errors(f"inspect the {kind} {name}"):
            try:
                info = (
                    api.inspect_network(name) if kind == "network" else api.inspect_container(name)
                )
            except docker.errors.NotFound:
                return {}, None
        labels = (info.get("Labels") if kind == "network" else info["Config"].get("Labels")) or {}
        return dict(labels), str(info["Id"])

    def _remove_network_and_users(self, network_id: str) -> None:
        """Remove a leftover network and the containers still attached to it."""
        with self._errors("inspect a leftover network"):
            try:
                info = self._client().inspect_network(network_id)
            except docker.errors.NotFound:
                return
        self._remove_containers(list((info.get("Containers") or {}).keys()))
        self._remove_network(network_id)

    def _write_files(
        self, pod: pods.PodPlan, container: pods.ContainerPlan, handle: DockerHandle
    ) -> list[str]:
        """The container's volume files on the host, bind-mounted read-only (one copy each)."""
        if not container.files:
            return []
        with self._lock:  # the pods of a game are created side by side
            if handle.files_dir is None:
                handle.files_dir = Path(
                    tempfile.mkdtemp(prefix=f"sim-ctrl-docker-{object_prefix(handle.context)}-")
                )
        folder = handle.files_dir / f"{pod.name}.{container.name}"
        folder.mkdir(mode=0o700)
        uid, gid = (int(part) for part in TEAM_USER.split(":")) if pod.is_team else (0, 0)
        binds = []
        for number, mounted in enumerate(container.files):
            path = folder / str(number)
            descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o400)
            with os.fdopen(descriptor, "wb") as out:
                out.write(mounted.content)
            try:  # readable by the container's user only
                os.chown(path, uid, gid)
            except PermissionError:  # a runner that is not root: readable by anyone mounting it
                os.chmod(path, 0o444)
            binds.append(f"{path}:{mounted.path}:ro")
        return binds

    def _require_image(self, image: str, container: pods.ContainerPlan | None) -> None:
        if image in self._known_images:
            return
        api = self._client()
        try:
            api.inspect_image(image)
        except docker.errors.ImageNotFound as error:
            user = f"container {container.key}" if container else "the infra containers"
            hint = (
                "build it with scripts/build-images"
                if pods.image_repository(image) in SIM_IMAGES
                else "build, pull or load it into that engine"
            )
            raise PermanentError(
                f"image {image} ({user}) is not in the Docker engine at {self.base_url}: {hint}"
            ) from error
        except (docker.errors.DockerException, requests.exceptions.RequestException) as error:
            raise self._unreachable(error) from error
        self._known_images.add(image)

    # ---- watching -------------------------------------------------------------------
    def _refresh(self, handle: DockerHandle) -> None:
        """One list call for the game's states; an inspect for each container that just ended."""
        if all(c.outcome is not None for c in handle.containers):
            return
        api = self._client()
        with self._errors("list the game's containers"):
            listed = api.containers(
                all=True, filters={"label": [f"{LABEL_NAMESPACE}={handle.context.namespace}"]}
            )
        states = {entry["Id"]: entry for entry in listed}
        for container in handle.containers:
            if container.outcome is not None:
                continue
            entry = states.get(container.id)
            if entry is None:
                container.outcome = ContainerOutcome(
                    container.pod, container.name, "terminated", 137, "removed"
                )
            elif entry.get("State") in ("exited", "dead"):
                container.outcome = self._ended(container)

    def _ended(self, container: _Container) -> ContainerOutcome:
        with self._errors(f"inspect container {container.key}"):
            state = self._client().inspect_container(container.id)["State"]
        code = int(state.get("ExitCode", -1))
        if state.get("OOMKilled"):
            reason = "OOMKilled"
        elif code == 0:
            reason = "Completed"
        else:
            reason = state.get("Error") or "Error"
        return ContainerOutcome(container.pod, container.name, "terminated", code, reason)

    def _logs(self, container_id: str) -> str:
        try:
            raw = self._client().logs(container_id, stdout=True, stderr=True)
        except docker.errors.NotFound:
            return ""
        except (docker.errors.DockerException, requests.exceptions.RequestException) as error:
            raise TemporaryError(f"cannot read container logs: {error}") from error
        return raw.decode("utf-8", "replace") if isinstance(raw, bytes) else str(raw)

    def _keep_logs(self, handle: DockerHandle) -> None:
        assert self.logs_dir is not None
        folder = self.logs_dir / handle.context.namespace
        again = 1
        while folder.exists():
            again += 1
            folder = self.logs_dir / f"{handle.context.namespace}.{again}"
        for container in handle.containers:
            path = folder / container.pod / f"{container.name}.log"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(self._logs(container.id), encoding="utf-8")

    # ---- removing -------------------------------------------------------------------
    def _remove_containers(self, ids: list[str]) -> None:
        if not ids:
            return
        api = self._client()

        def remove(container_id: str) -> None:
            try:
                api.remove_container(container_id, force=True, v=True)
            except docker.errors.NotFound:
                pass
            except docker.errors.APIError as error:
                if "already in progress" not in str(error):
                    raise

        with self._errors("remove containers"), ThreadPoolExecutor(PARALLEL_CALLS) as pool:
            for result in [pool.submit(remove, i) for i in ids]:
                result.result()

    def _remove_networks(self, networks: list[str]) -> None:
        if len(networks) < 2:
            for network in networks:
                self._remove_network(network)
            return
        with ThreadPoolExecutor(min(PARALLEL_CALLS, len(networks))) as pool:
            for result in [pool.submit(self._remove_network, n) for n in networks]:
                result.result()

    def _remove_network(self, network: str) -> None:
        try:
            self._client().remove_network(network)
        except docker.errors.NotFound:
            pass
        except (docker.errors.DockerException, requests.exceptions.RequestException) as error:
            raise TemporaryError(f"cannot remove network {network}: {error}") from error

    # ---- the engine -----------------------------------------------------------------
    def _client(self) -> docker.APIClient:
        with self._lock:
            if self._api is None:
                try:
                    api = docker.APIClient(
                        base_url=self.base_url, version="auto", timeout=DOCKER_API_TIMEOUT_SECONDS
                    )
                except (docker.errors.DockerException, requests.exceptions.RequestException) as e:
                    raise self._unreachable(e) from e
                found = tuple(int(part) for part in str(api.api_version).split(".")[:2])
                if found < MIN_API_VERSION:
                    raise TemporaryError(
                        f"the Docker engine at {self.base_url} speaks API {api.api_version}; "
                        f"the docker backend needs {'.'.join(map(str, MIN_API_VERSION))} "
                        "(Docker Engine 20.10 or later): upgrade it, or point DOCKER_HOST at "
                        "a newer engine"
                    )
                self._api = api
            return self._api

    def _unreachable(self, error: Exception) -> TemporaryError:
        return TemporaryError(
            f"cannot reach the Docker engine at {self.base_url} ({error}): start dockerd, or "
            "point DOCKER_HOST at a running engine (scripts/docker-engine starts one)"
        )

    @contextlib.contextmanager
    def _errors(self, what: str) -> Iterator[None]:
        try:
            yield
        except docker.errors.ImageNotFound as error:
            raise PermanentError(f"cannot {what}: {error.explanation or error}") from error
        except docker.errors.APIError as error:
            raise TemporaryError(
                f"the Docker engine refused to {what}: {error.explanation or error}"
            ) from error
        except (docker.errors.DockerException, requests.exceptions.RequestException) as error:
            raise self._unreachable(error) from error

    @staticmethod
    def _own(handle: Handle) -> DockerHandle:
        if not isinstance(handle, DockerHandle):
            raise TypeError(f"not a docker backend handle: {handle!r}")
        return handle


_said_lock = threading.Lock()
_said: set[str] = set()
"""Why games of this runner run without CPU placement, as said in the log (once each)."""


def _asked_for(tag: str) -> None:
    """Record that the images of `tag` are in use, so scripts/build-images keeps them."""
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    marker = cache / "sim_ctrl" / "build-images" / "used" / tag
    with contextlib.suppress(OSError):  # no such folder: nobody prunes with it here
        marker.touch()


def object_prefix(context: GameContext) -> str:
    """What the names of a game's networks and containers start with: its namespace and
    the first `STORE_NAME_CHARS` of the store digest (`sim-t-000007-a-vs-b-1-3f2a9c1d`),
    so that runners of two job stores on one engine never want the same name."""
    store = context.store[:STORE_NAME_CHARS]
    return f"{context.namespace}-{store}" if store else context.namespace


def _labels(context: GameContext) -> dict[str, str]:
    return {
        LABEL: "1",
        LABEL_JOB: context.job_name,
        LABEL_NAMESPACE: context.namespace,
        LABEL_CLAIM: context.claim,
        LABEL_RUNNER: context.runner,
        LABEL_STORE: context.store,
    }


def _entries(plan: pods.GamePlan) -> list[tuple[pods.PodPlan, pods.ContainerPlan]]:
    return [(pod, container) for pod in plan.pods for container in pod.containers]


def _game_key(labels: dict[str, str]) -> tuple[str, str, str]:
    return (
        labels.get(LABEL_JOB, ""),
        labels.get(LABEL_CLAIM, ""),
        labels.get(LABEL_NAMESPACE, ""),
    )
