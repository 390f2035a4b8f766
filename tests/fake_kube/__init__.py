"""A fake Kubernetes API server and kubelet for testing the Kubernetes backend without a cluster.

`server.FakeApiServer` speaks the API over HTTP on loopback (the official
client talks to it unchanged); `kubelet.FakeKubelet` runs the pods it holds
as local processes and writes their statuses back.
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType

from fake_kube.kubelet import FakeKubelet
from fake_kube.server import FakeApiServer, FakeCluster
from sim_ctrl.runner.backends.kubernetes import KubernetesBackend, KubeSettings
from sim_ctrl.testing import templates_copy

__all__ = [
    "SHORT_GAME",
    "FakeApiServer",
    "FakeCluster",
    "FakeKube",
    "FakeKubelet",
    "short_templates",
]

SHORT_GAME = ["--rule", "production_time=60", "--rule", "overtime=0"]


def short_templates(folder: Path, refbox_args: list[str]) -> Path:
    """The shipped templates in `folder` with `refbox_args` added to the refbox command."""
    return templates_copy(folder.parent, refbox_args, name=folder.name)


TEST_SETTINGS = {
    "backoff_seconds": 0.02,
    "backoff_max_seconds": 0.2,
    "request_timeout": 10.0,
    "namespace_gone_seconds": 20.0,
}
"""Shorter waits than the defaults: the fake server answers at once."""


class FakeKube:
    """A fake API server with a kubelet and a kubeconfig for it; a context manager."""

    def __init__(self, folder: Path, **settings: object) -> None:
        self.folder = folder
        self.server = FakeApiServer()
        self.cluster: FakeCluster = self.server.cluster
        self.kubelet = FakeKubelet(self.cluster, folder / "kubelet")
        self.kubeconfig = folder / "kubeconfig"
        self.settings = KubeSettings(
            kubeconfig=str(self.kubeconfig),
            **{**TEST_SETTINGS, **settings},  # type: ignore[arg-type]
        )

    def backend(self, logs_dir: Path | None = None) -> KubernetesBackend:
        return KubernetesBackend(logs_dir, self.settings)

    def namespaces(self) -> list[str]:
        return [n["metadata"]["name"] for n in self.cluster.list("namespaces", None)]

    def __enter__(self) -> FakeKube:
        self.server.start()
        self.server.kubeconfig(self.kubeconfig)
        self.kubelet.__enter__()
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.kubelet.__exit__(kind, error, traceback)
        self.server.stop()
