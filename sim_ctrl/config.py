"""Defaults of the orchestration side, in one place, each with its unit and reason.

Commands take these as option defaults; every shared option can also be set
with a `SIM_CTRL_*` environment variable (the names below).
"""

from __future__ import annotations

from pathlib import Path

ENV_DB = "SIM_CTRL_DB"
ENV_TEMPLATES = "SIM_CTRL_TEMPLATES"
ENV_BACKEND = "SIM_CTRL_BACKEND"
ENV_LOGS = "SIM_CTRL_LOGS"
ENV_IMAGE_TAG = "SIM_CTRL_IMAGE_TAG"
"""Docker backend: run the sim-ctrl images' `latest` as this tag (scripts/build-images
prints it: a content hash of the sources), so a run uses exactly the images built."""

MAX_TRIES = 3
"""Attempts per job before it is `failed` (DESIGN: up to three tries)."""
LEASE_SECONDS = 15.0
"""Wall seconds a claim stays valid without a heartbeat; then any runner may reclaim.
A killed runner's game is played again once it has run out (its processes end
with it; an expired lease skips the retry backoff). Short, because the reclaim
waits for it; not shorter, because a store that is busy for longer than it
(another runner's long write, a slow disk) makes the running games lose their
claims."""
HEARTBEAT_SECONDS = 5.0
"""Wall seconds between heartbeats while a game runs: a third of the lease, so two
beats in a row may fail (a store hiccup) before the claim runs out."""
RETRY_BACKOFF_SECONDS = 30.0
"""Wall seconds before a job whose last try failed is claimed again (not after an
expired lease: the runner died, the game did not fail). rc11-sim-ctrl's
runner waits 15 min for a cluster to settle; on one machine half a minute is
enough for a port or a process to clear."""
GAME_TIMEOUT_SECONDS = 300.0
"""Wall seconds a game may take before the attempt counts as failed (a lockstep
game takes about a second; a realtime game at scale 1 needs 20 minutes: raise it)."""
TEARDOWN_TIMEOUT_SECONDS = 10.0
DOCKER_API_TIMEOUT_SECONDS = 60.0
"""Wall seconds one Docker engine API call may take before it counts as a failure
(a busy engine on two cores can take seconds to create a container)."""
"""Wall seconds a backend waits for containers to stop before killing them."""
WATCHDOG_POLL_SECONDS = 0.5
"""Wall seconds between the checks of a local game's process that its runner lives
(`sim_ctrl.lifeline`): the longest it outlives a killed runner when the
parent-death signal missed it (a process started through a wrapper)."""
ENV_FORK_SERVER = "SIM_CTRL_FORK_SERVER"
FORK_SERVER = True
"""Local backend: start sim_ctrl's own game processes (rcll-refbox, run-game,
rcll-agent) as forks of a pre-imported fork server (`sim_ctrl.zygote`), which
saves the 50–110 ms of CPU each spends importing when exec'd; a team's own
command is exec'd either way. `SIM_CTRL_FORK_SERVER=0` exec's everything (debugging)."""
ENV_CPU_PLACEMENT = "SIM_CTRL_CPU_PLACEMENT"
CPU_PLACEMENT_MODES = ("auto", "off")
CPU_PLACEMENT = "auto"
"""Local and Docker backends (`sim_ctrl.runner.placement`): auto puts all processes
of a lockstep game on one CPU of the runner's allowed set, the runner's concurrent
games spread over its CPUs least-used first. A lockstep game is a chain of round
trips that never uses two CPUs at once; on different CPUs each message wakes an
idle one (~40 µs each way on this 2-core VM: a round trip 77-92 µs against 7 µs on
one CPU). Realtime games are never placed (two teams on one CPU would compete for
it). off: leave affinity to the OS (two runners on one machine, see docs/local.md)."""
FORK_SERVER_START_TIMEOUT_SECONDS = 60.0
"""Wall seconds the fork server may take to import the game modules and say it is
ready (about 0.3 s of CPU; generous for a loaded machine); then processes are exec'd."""
FORK_SERVER_REPLY_TIMEOUT_SECONDS = 30.0
"""Wall seconds the fork server may take to answer one request before it counts as
hung (it is stopped with its children, and processes are exec'd from then on)."""
FORK_SERVER_ARGV_ROOM_BYTES = 4096
"""Bytes of room for a forked child's command line as /proc shows it (a game
process's is ~300); a longer command line is exec'd."""
FORK_SERVER_ENV_ROOM_BYTES = 32768
"""Bytes of room for a forked child's environment as /proc shows it (a game
process's is ~1 KiB); a larger environment is exec'd."""
KUBERNETES_VERSION = "1.37.0"
"""Kubernetes version rendered manifests are validated against (kubernetes-validate)."""
REFBOX_PORT = 4444
"""The refbox service port (the templates)."""
JOB_NAME_DIGITS = 6
"""Job names are T:000001:A-vs-B."""

RATING_BOOTSTRAP_SAMPLES = 1000
"""Resamples of the games behind print-results' 95 % rating intervals and rank
ranges (1000 keeps the 2.5 % tails at 25 samples each; a fit takes ~1 ms)."""
RATING_BOOTSTRAP_SEED = 1
"""Seed of the bootstrap resampling, so the same games give the same intervals."""
RATING_PRIOR = 0.1
"""Weight of the Gaussian prior on log-strengths (a ridge, in 1/log-strength²; sd
≈ 3.2, i.e. ±1370 Elo points): keeps a team that won or lost every game at a
finite rating (4 games won of 4 put it ~700 Elo points up, not thousands), and
moves a rating fitted on hundreds of games by a point or two."""
HTML_REPLAYS = 50
"""Games print-results --html writes a replay of (--replays): a 900 s game's replay
is ~200 KB, so 50 make ~10 MB; the other games are listed without one."""
RATING_ELO_BASE = 1500.0
"""Ratings print on the Elo scale: 1500 + 400/ln 10 · log-strength (so a 400
point gap means 10:1 odds of a win against a loss)."""


def default_db_url() -> str:
    """The embedded default store: an SQLite file in the user's data directory."""
    import platformdirs  # not at import: every game process imports this module

    return f"sqlite:///{Path(platformdirs.user_data_dir('sim_ctrl')) / 'jobs.sqlite'}"


def default_templates_dir() -> Path:
    """The templates shipped with sim_ctrl (package data: sim_ctrl/templates/, so every
    install and image has them); `--templates` / `SIM_CTRL_TEMPLATES` choose another folder."""
    return Path(__file__).resolve().parent / "templates"


def default_logs_dir() -> Path:
    import platformdirs

    return Path(platformdirs.user_data_dir("sim_ctrl")) / "logs"


# ---- the Kubernetes backend (sim_ctrl.runner.backends.kubernetes) ----------------
ENV_TOURNAMENT = "SIM_CTRL_TOURNAMENT"
ENV_PARALLEL = "SIM_CTRL_PARALLEL"
ENV_RUN_AT_MOST = "SIM_CTRL_RUN_AT_MOST"
ENV_RETAIN_LOGS = "SIM_CTRL_RETAIN_LOGS"
ENV_WORKER = "SIM_CTRL_WORKER"
"""run-sim-jobs options as environment variables (the cluster Job sets them; the
worker name comes from the downward API: the runner pod's name)."""
ENV_KUBE_CONTEXT = "SIM_CTRL_KUBE_CONTEXT"
"""The kubeconfig context run-sim-jobs uses (`--kube-context`); the file is KUBECONFIG's."""
ENV_IMAGE_PULL_SECRETS = "SIM_CTRL_IMAGE_PULL_SECRETS"
"""Comma-separated Secrets of the runner's namespace copied into every game namespace."""
ENV_KUBE_UNSCHEDULABLE_SECONDS = "SIM_CTRL_KUBE_UNSCHEDULABLE_SECONDS"
KUBE_UNSCHEDULABLE_SECONDS = 120.0
"""Wall seconds a game pod may stay Unschedulable before the try fails (a cluster
autoscaler needs a minute or two to add a node)."""
KUBE_WATCH_SECONDS = 60
"""Seconds a pod watch asks the API server to keep open; then it is renewed by a list."""
KUBE_REQUEST_TIMEOUT_SECONDS = 30.0
"""Wall seconds an API request (and a watch's silence beyond its own length) may take."""
KUBE_API_ATTEMPTS = 6
"""Tries of an API call answered 429 or 5xx (or not at all) before the try of the game fails."""
KUBE_BACKOFF_SECONDS = 0.25
"""First wait before retrying an API call; doubled per retry, with full jitter."""
KUBE_BACKOFF_MAX_SECONDS = 8.0
"""Longest wait between two tries of an API call (a Retry-After header may ask for more)."""
KUBE_NAMESPACE_GONE_SECONDS = 120.0
"""Wall seconds a leftover namespace of a dead claim may take to disappear before the
new try gives up (deleting a namespace waits for its pods to stop)."""
