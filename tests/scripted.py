"""Agents for whole-game tests: a scripted agent, each robot running a given
task script, and `Awake`, which wraps an agent and never lets it sleep.

Scripts are generators of `sim_ctrl.protocol.tasks` actions; the building
blocks below produce the production chains step by step (Figure 4).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from sim_ctrl.protocol.agent import Agent
from sim_ctrl.protocol.tasks import Prepare, Skill, Task, TaskAgent, WaitUntil

Script = Callable[["ScriptedAgent"], Task]
BS_DISPENSING = frozenset({"PROCESSING", "PROCESSED", "READY-AT-OUTPUT"})


class Awake(Agent):
    """Wraps an agent and never sleeps: the reference game."""

    def __init__(self, inner: Agent):
        self.inner = inner
        self.name = inner.name

    def setup(self, hello: dict[str, Any]) -> None:
        self.inner.setup(hello)

    def step(self, now: float, messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return self.inner.step(now, messages)


class ScriptedAgent(TaskAgent):
    name = "scripted"

    def __init__(self, scripts: dict[int, Script]):
        super().__init__()
        self.scripts = scripts
        self.started: set[str] = set()
        self.failures: list[str] = []
        self.finished: set[str] = set()

    def setup(self, hello: dict[str, Any]) -> None:
        super().setup(hello)
        self.prefix = hello["color"][0]

    def next_task(self, robot: str) -> Task | None:
        number = int(robot.rsplit("R", 1)[1])
        if robot in self.started or number not in self.scripts:
            return None
        self.started.add(robot)
        return self._wrap(robot, self.scripts[number](self))

    def _wrap(self, robot: str, task: Task) -> Task:
        yield from task
        self.finished.add(robot)

    def task_failed(self, robot: str, error: BaseException) -> None:
        self.failures.append(f"{robot}: {error}")

    # ---- building blocks (robot names are full names, e.g. "C-R1") ------
    def m(self, suffix: str) -> str:
        return f"{self.prefix}-{suffix}"

    def enter(self, robot: str, wait: float = 0.0) -> Task:
        team = "CYAN" if self.prefix == "C" else "MAGENTA"
        yield Skill(robot, f'drive_into_field{{team="{team}", wait={wait}}}')

    def goto(self, robot: str, place: str) -> Task:
        yield Skill(robot, f'ppgoto{{place="{place}"}}')

    def fetch_base(self, robot: str, color: str = "BASE_RED") -> Task:
        bs = self.m("BS")
        yield from self.goto(robot, f"{bs}-O")
        yield Prepare(bs, {"side": "OUTPUT", "color": color}, accepted=BS_DISPENSING)
        yield WaitUntil(lambda w: w.machine_state(bs) == "READY-AT-OUTPUT", timeout=30)
        yield Skill(robot, f'get_product_from{{place="{bs}", side="output"}}')

    def to_slide(self, robot: str, rs: str) -> Task:
        yield Skill(robot, f'bring_product_to{{place="{rs}", side="input", slide=true}}')

    def add_bases(self, robot: str, rs: str, count: int, color: str = "BASE_RED") -> Task:
        """Feed `count` additional bases from the BS into the slide of `rs` (rules §4.5)."""
        for _ in range(count):
            yield from self.fetch_base(robot, color)
            yield from self.to_slide(robot, rs)

    def feed(self, robot: str, machine: str, params: dict[str, Any]) -> Task:
        """Prepare `machine`, put the held piece in, wait for and take the result."""
        yield from self.goto(robot, f"{machine}-I")
        yield Prepare(machine, params)
        yield Skill(robot, f'bring_product_to{{place="{machine}", side="input"}}')
        yield WaitUntil(lambda w: w.machine_state(machine) == "READY-AT-OUTPUT", timeout=120)
        yield Skill(robot, f'get_product_from{{place="{machine}", side="output"}}')

    def buffer_cap(self, robot: str, cs: str, spot: str = "LEFT") -> Task:
        yield Skill(robot, f'get_product_from{{place="{cs}", shelf="{spot}"}}')
        yield from self.feed(robot, cs, {"operation": "RETRIEVE_CAP"})
        yield Skill(robot, 'ax12gripper{command="OPEN"}')

    def deliver(self, robot: str, gate: int, not_before: float = 0.0) -> Task:
        ds = self.m("DS")
        yield from self.goto(robot, f"{ds}-I")
        yield WaitUntil(lambda w: w.time >= not_before)
        yield Prepare(ds, {"gate": gate})
        yield Skill(robot, f'bring_product_to{{place="{ds}", side="input"}}')
        yield WaitUntil(lambda w: w.machine_state(ds) == "IDLE", timeout=60)

    def build(
        self,
        robot: str,
        base: str,
        rings: Sequence[tuple[str, str, int]],
        cs: str,
        spot: str = "LEFT",
    ) -> Task:
        """Make a product and keep holding it (docs/rules.md §4).

        Buffers a cap at `cs`, loads every ring's additional bases into its
        RS slide first (the robot has one gripper), then takes a `base` from
        the BS, mounts the rings bottom to top and the cap. `rings` holds
        (RS, ring colour, additional bases) per ring, bottom to top; `spot`
        is the shelf spot the cap carrier is taken from.
        """
        yield from self.buffer_cap(robot, cs, spot)
        for rs, _color, bases in rings:
            yield from self.add_bases(robot, rs, bases)
        yield from self.fetch_base(robot, base)
        for rs, color, _bases in rings:
            yield from self.feed(robot, rs, {"ring_color": color})
        yield from self.feed(robot, cs, {"operation": "MOUNT_CAP"})
