"""One robot of the `clips` agent: a CLIPS engine deciding, Python executing.

`ClipsRobot` drives exactly one robot (the refbox's `robot` role). It keeps
the protocol's `World`, mirrors it into CLIPS facts (world.clp), runs the
rules (tasks.clp, recovery.clp) whenever the robot needs a decision, and
executes what the rules ask for (`execute`, `enter`, `dispose`, `clear`,
`flush` and the stocking chores `stock` and `fill` facts) as sequences of
skills and prepares with the SDK's task runtime
(`sim_ctrl.protocol.tasks`), answering each with a `step-result` fact.

Teammates run their own `ClipsRobot` (in their own robot pods) and
coordinate only over the refbox's team channel (`send_team_message`, see
docs/protocol.md): `Board` keeps what they said — who holds which resource
(an order unit, a machine), the bases on each ring station's slide, which
cap station has a cap buffered. A claim goes to the earliest claimant (then
the lowest robot number) once every teammate had a step to see it; the rest
wait in line. `sim_ctrl.agents.clips.team.ClipsAgent` is what the registry
hands out: it runs one `ClipsRobot` per robot in process, or just this one
over the wire.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Generator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import clips

from sim_ctrl.agents.greedy_world import Paths, Timing, order_points
from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.sleep import ROUTINE_KINDS
from sim_ctrl.protocol.tasks import ActionFailed, Prepare, Skill, Task, TaskAgent, WaitUntil
from sim_ctrl.protocol.world import World

log = logging.getLogger(__name__)

TEAM_SEND = "send_team_message"
"""The team channel request (docs/protocol.md); teammates get a `team_message`."""
TEAM_MESSAGE = "team_message"
RULES = Path(__file__).parent / "rules"
RULE_FILES = ("world.clp", "tasks.clp", "recovery.clp")
"""Loaded in this order from the package's rules/ folder."""

LOCK_TIMEOUT = 150.0
"""Game seconds a robot waits in line for a machine before its step fails."""
PROCESS_TIMEOUT = 150.0
"""Game seconds to wait for a machine to finish with a piece."""
ENTRY_SPACING = 6.0
"""Seconds between the robots' drives into the field (the entry holds one robot)."""
SHELF_SPOTS = ("LEFT", "MIDDLE", "RIGHT")
GRAB_TRIES = 3
"""Grabs of a piece before a step fails (a grab misses by chance)."""
FREE_STATES = frozenset({"IDLE", "WAIT-IDLE"})
CHORE_CLAIM_TIMEOUT = 10.0
"""Game seconds a chore's claim may take to be decided (one step, normally)."""
CHORE_AVOID = 30.0
"""Game seconds a machine is left alone after a chore there failed."""
TEAM_KINDS = frozenset({TEAM_MESSAGE})
"""What `not_news` adds while the robot is busy (sim_ctrl.protocol.sleep kinds)."""
NEVER = 1.0e9
"""What `next-wake` (tasks.clp) answers when no time condition is pending."""
START_MARGIN = 40.0
"""Game seconds a product is started earlier than its estimate says (waits, contention)."""


class BoardWait(WaitUntil):
    """A wait whose predicate reads the board (claims): team messages are news."""


@dataclass
class Board:
    """What the team channel told us, and what we told it (one robot's view)."""

    me: int
    claims: dict[str, dict[int, float]] = field(default_factory=dict)
    """Resource -> robot number -> game time it was claimed."""
    slide: dict[str, int] = field(default_factory=dict)
    reserved: dict[str, dict[int, int]] = field(default_factory=dict)
    """Ring station -> robot number -> bases it reserved on the slide."""
    caps: dict[str, bool] = field(default_factory=dict)
    version: int = 0

    def holder(self, resource: str) -> int | None:
        claimants = self.claims.get(resource)
        if not claimants:
            return None
        return min(claimants, key=lambda robot: (claimants[robot], robot))

    def claim(self, robot: int, resource: str, at: float) -> None:
        self.claims.setdefault(resource, {}).setdefault(robot, at)
        self.version += 1

    def release(self, robot: int, resource: str) -> None:
        claimants = self.claims.get(resource, {})
        if claimants.pop(robot, None) is not None:
            self.version += 1
        if not claimants:
            self.claims.pop(resource, None)

    def available(self, rs: str) -> int:
        """Bases on the slide that no teammate has reserved."""
        others = sum(n for robot, n in self.reserved.get(rs, {}).items() if robot != self.me)
        return self.slide.get(rs, 0) - others

    def apply(self, sender: int, message: dict[str, Any]) -> None:
        """Fold a teammate's team message in (unknown kinds are ignored)."""
        kind = message.get("kind")
        if kind == "claim":
            self.claim(sender, str(message["resource"]), float(message["at"]))
        elif kind == "release":
            self.release(sender, str(message["resource"]))
        elif kind == "slide":
            self.slide[str(message["rs"])] = int(message["bases"])
        elif kind == "reserve":
            self.reserved.setdefault(str(message["rs"]), {})[sender] = int(message["bases"])
        elif kind == "cap":
            self.caps[str(message["cs"])] = bool(message["buffered"])
        self.version += 1


def _string(text: str) -> str:
    """`text` as a CLIPS string literal."""
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


class ClipsRobot(TaskAgent):
    """Drives one robot; the rules decide (see the module docstring)."""

    name = "clips"
    NOT_NEWS = ROUTINE_KINDS
    """Its waits read machine states, claims and the clock; the facts read only its
    own robot's pose, which changes only while it runs a skill (TaskAgent.NOT_NEWS)."""
    NEWS_BY_ACTIONS = True
    """Its waits name their machines (claims are team messages: news); the facts
    are synced from the world only when the rules choose, after news; the board
    takes each machine state in turn (`fold`)."""

    def __init__(self) -> None:
        super().__init__()
        self.env = clips.Environment()
        for rule_file in RULE_FILES:
            self.env.load(str(RULES / rule_file))
        self.env.reset()
        self._facts: dict[str, Any] = {}
        self._machine_facts: dict[str, Any] = {}
        self._order_facts: list[Any] = []
        self._ringed: set[int] = set()
        """Orders whose `order-rings` fact is asserted (once: world.clp says why)."""
        self._claim_facts: list[Any] = []
        self._stock_facts: list[Any] = []
        self._seen: dict[str, Any] = {}
        self._pending_claims: dict[str, int] = {}
        self._step_no = 0
        self._running: Any = None  # the (execute) fact being run
        self._decided: list[Any] = []
        self._task_active = False
        self._idle_until = 0.0
        self.piece_at = ""
        self.left_prepared = ""

    # ---- setup -------------------------------------------------------------
    def setup(self, hello: dict[str, Any]) -> None:
        super().setup(hello)
        self.robot = str(hello.get("robot") or hello["robots"][0])
        self.robot_names = [self.robot]
        self.number = int(self.robot.rsplit("R", 1)[1])
        self.prefix = str(hello["color"])[0]
        config = hello.get("config", {})
        self.timing = Timing.from_config(config)
        self.paths = Paths(hello["navgraph"])
        self.board = Board(self.number)
        self.game_end = float(config.get("production_time", 900.0))
        self.overtime = float(config.get("overtime", 300.0))
        self.max_slide = int(config.get("max_loaded_bases", 3))
        self.exclusive = {
            node["name"]
            for node in hello["navgraph"]["nodes"]
            if {"mps", "entry"} & set(node.get("properties", {}))
        }
        template = self.env.find_template
        self._facts["game"] = template("game").assert_fact(time=0.0, end=self.game_end)
        self._facts["me"] = template("me").assert_fact(name=self.robot, number=self.number)
        template("settings").assert_fact(
            **{
                "max-slide": self.max_slide,
                "start-margin": START_MARGIN,
                "ds-time": self.timing.ds,
            }
        )
        caps = {
            config.get("cs1_cap_color", "CAP_GREY"): f"{self.prefix}-CS1",
            config.get("cs2_cap_color", "CAP_BLACK"): f"{self.prefix}-CS2",
        }
        for color, cs in caps.items():
            template("cap-station").assert_fact(name=cs, color=color)
            self.board.caps[cs] = False

    # ---- the team channel ----------------------------------------------------
    def _tell(self, **message: Any) -> None:
        self._outbox.append(msg.request(TEAM_SEND, {"message": message}))

    def _claim(self, resource: str) -> None:
        now = self.now
        self.board.claim(self.number, resource, now)
        self._pending_claims[resource] = self._step_no
        self._tell(kind="claim", resource=resource, at=now)

    def _release(self, resource: str) -> None:
        self._pending_claims.pop(resource, None)
        if self.number in self.board.claims.get(resource, {}):
            self.board.release(self.number, resource)
            self._tell(kind="release", resource=resource)

    def _holds(self, resource: str) -> bool:
        """Whether our claim on `resource` has won (teammates had a step to object)."""
        if self._pending_claims.get(resource, self._step_no) >= self._step_no:
            return False
        return self.board.holder(resource) == self.number

    def _set_slide(self, rs: str, bases: int) -> None:
        self.board.slide[rs] = max(bases, 0)
        self._tell(kind="slide", rs=rs, bases=self.board.slide[rs])

    def _reserve(self, rs: str, bases: int) -> None:
        self.board.reserved.setdefault(rs, {})[self.number] = bases
        self._tell(kind="reserve", rs=rs, bases=bases)

    def _set_cap(self, cs: str, buffered: bool) -> None:
        self.board.caps[cs] = buffered
        self._tell(kind="cap", cs=cs, buffered=buffered)

    # ---- Agent interface ---------------------------------------------------------
    @property
    def now(self) -> float:
        assert self.world is not None
        return self.world.time

    def step(self, now: float, messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
        self._step_no += 1
        return super().step(now, messages)

    def fold(self, now: float, messages: list[dict[str, Any]]) -> None:
        """Teammates' messages onto the board, then the news into the world and the
        board (TaskAgent.fold: each machine_info slept through in turn)."""
        world = self.world
        assert world is not None
        for message in messages:
            if message.get("method") == TEAM_MESSAGE:
                params = message.get("params", {})
                sender = str(params.get("from", ""))
                body = params.get("message")
                if sender.startswith(f"{self.prefix}-R") and isinstance(body, dict):
                    try:
                        self.board.apply(int(sender.rsplit("R", 1)[1]), body)
                    except (KeyError, TypeError, ValueError):
                        log.debug("%s: unreadable team message %r", self.robot, body)
        super().fold(now, messages)
        if world.running:
            self._observe_machines(world)

    def _observe_machines(self, world: World) -> None:
        for name, machine in world.machines.items():
            before = self._seen.get(name)
            if before == machine.state:
                continue
            self._seen[name] = machine.state
            if machine.state == "BROKEN":
                # A broken machine loses its pieces, its cap and its slide (rules §3.8).
                if name in self.board.slide:
                    self.board.slide[name] = 0
                if name in self.board.caps:
                    self.board.caps[name] = False
                if self.piece_at == name:
                    self.piece_at = ""

    # ---- facts ------------------------------------------------------------------
    def _sync_facts(self) -> None:
        world = self.world
        assert world is not None
        env = self.env
        end = self.game_end + (self.overtime if world.overtime else 0.0)
        info = world.robots.get(self.robot)
        holding = bool(info and info.holding)
        in_field = bool(info and info.in_field)
        me = self._facts["me"]
        state = (holding, in_field, self.piece_at, self.left_prepared)
        if state != self._seen.get("#me"):
            self._seen["#me"] = state
            # CLIPS's own modify, not clipspy's `modify_slots`: clipspy keeps one fact
            # modifier per environment, and CLIPS 6.4.2 miscounts the memory it frees when
            # that modifier moves between templates of different sizes (the game fact is
            # modified every step), then reports "[ENVRNMNT8] Environment data not fully
            # deallocated" when the environment is destroyed.
            env.eval(
                f"(modify {me.index} (holding {str(holding).upper()}) "
                f"(in-field {str(in_field).upper()}) (piece-at {_string(self.piece_at)}) "
                f"(left-prepared {_string(self.left_prepared)}))"
            )
        template = env.find_template
        if world.machines is not self._seen.get("#machines"):
            self._seen["#machines"] = world.machines
            for name, machine in world.machines.items():
                fact = self._machine_facts.get(name)
                if fact is not None and fact["state"] == machine.state:
                    continue
                if fact is not None:
                    fact.retract()
                self._machine_facts[name] = template("machine").assert_fact(
                    name=name, type=machine.type, state=machine.state
                )
                if machine.type == "RS" and fact is None:
                    template("ring-station").assert_fact(
                        name=name, colors=list(machine.ring_colors)
                    )
                    self.board.slide.setdefault(name, 0)
        if world.ring_requirements and "#rings" not in self._seen:
            self._seen["#rings"] = True
            for color, bases in world.ring_requirements.items():
                template("ring-cost").assert_fact(color=color, bases=int(bases))
        if world.orders is not self._seen.get("#orders"):
            self._seen["#orders"] = world.orders
            for fact in self._order_facts:
                fact.retract()
            self._order_facts = []
            for order in world.orders.values():
                if order.id not in self._ringed:
                    self._ringed.add(order.id)
                    template("order-rings").assert_fact(
                        order=order.id, rings=list(order.ring_colors)
                    )
                register = min(order.delivery_period_end, end)
                estimate, cap_part = self._estimate(order.ring_colors)
                self._order_facts.append(
                    template("order").assert_fact(
                        id=order.id,
                        complexity=order.complexity,
                        base=order.base_color,
                        cap=order.cap_color,
                        begin=order.delivery_period_begin,
                        end=order.delivery_period_end,
                        gate=order.delivery_gate,
                        points=order_points(order, register, world.ring_requirements),
                        estimate=estimate,
                        **{"cap-part": cap_part},
                    )
                )
                for unit in range(order.delivered(world.color) + 1, order.quantity_requested + 1):
                    self._order_facts.append(
                        template("order-unit").assert_fact(order=order.id, unit=unit)
                    )
        stocked = (
            tuple(sorted(self.board.slide.items())),
            tuple(sorted(cs for cs, buffered in self.board.caps.items() if buffered)),
        )
        if stocked != self._seen.get("#stock"):
            self._seen["#stock"] = stocked
            for fact in self._stock_facts:
                fact.retract()
            slides, caps = stocked
            self._stock_facts = [
                template("slide").assert_fact(station=rs, bases=bases) for rs, bases in slides
            ]
            self._stock_facts += [template("cap-buffered").assert_fact(station=cs) for cs in caps]
        if self.board.version != self._seen.get("#board"):
            self._seen["#board"] = self.board.version
            for fact in self._claim_facts:
                fact.retract()
            self._claim_facts = []
            for resource in self.board.claims:
                holder = self.board.holder(resource)
                if holder is not None:
                    self._claim_facts.append(
                        template("claim").assert_fact(resource=resource, robot=holder)
                    )
        # Last: the rules' tests that call functions on other facts (claims, stocked
        # caps) are evaluated again when the game fact changes, with all of them current.
        self._facts["game"].modify_slots(time=float(world.time), end=end)

    def _estimate(self, rings: tuple[str, ...]) -> tuple[float, float]:
        """Game seconds from taking an order to its product in the DS (rough), and
        the part of them that buffering the cap takes (saved when a cap is stocked).

        Calibrated on whole games: a C0 takes ~165 s with the cap to buffer, ~95 s
        with a cap stocked at its cap station.
        """
        t = self.timing
        leg = 8.0 * t.seconds_per_metre  # a typical drive
        handle = t.handle + 5.0
        base = leg + t.bs + t.transfer + handle
        cap = 2 * (leg + handle) + t.cs + t.transfer
        per_ring = 2 * (leg + handle) + t.rs + t.transfer
        feed = leg * 2 + t.bs + 2 * handle
        assert self.world is not None
        bases = sum(int(self.world.ring_requirements.get(c, 0)) for c in rings)
        total = base + cap + (leg + handle + t.cs + t.transfer) + leg + handle
        total += per_ring * len(rings) + feed * bases
        if rings:
            total -= cap * 0.5  # the cap is buffered while the last ring is mounted
            return total, cap * 0.5
        return total, cap

    def _run_rules(self) -> None:
        self._sync_facts()
        for resource, sent in list(self._pending_claims.items()):
            if sent >= self._step_no or not resource.startswith("order-"):
                continue
            del self._pending_claims[resource]
            won = self.board.holder(resource) == self.number
            self.env.find_template("granted" if won else "lost").assert_fact(resource=resource)
            if not won:
                self._release(resource)
        self.env.run()
        decided: tuple[Any, ...] = self.env.eval("(decisions)")
        self._decided = []
        self._task_active = False
        for fact in decided:
            name = fact.template.name
            if name == "outbox":
                resource = str(fact["resource"])
                if fact["kind"] == "claim":
                    self._claim(resource)
                else:
                    self._release(resource)
                fact.retract()
            elif name == "task":
                self._task_active = True
            else:
                self._decided.append(fact)

    def _find_all(self, template: str, test: str = "TRUE") -> tuple[Any, ...]:
        found: tuple[Any, ...] = self.env.eval(f"(find-all-facts ((?f {template})) {test})")
        return found

    # ---- choosing what to do ------------------------------------------------------
    def next_task(self, robot: str) -> Task | None:
        world = self.world
        assert world is not None
        self._idle_until = 0.0
        self._run_rules()
        if any(resource.startswith("order-") for resource in self._pending_claims):
            return None  # wait a step for the teammates to object
        if self._decided:
            self._running = self._decided[0]
            return self._execute(self._running)
        if not self._task_active:
            # No task: the machines we claimed (or wait in line for) are free again.
            for resource in list(self.board.claims):
                if not resource.startswith("order-"):
                    self._release(resource)
        info = world.robots.get(robot)
        if info is not None and info.in_field and info.location in self.exclusive:
            return self._step_aside(info.location)
        wake = float(self.env.eval(f"(next-wake {float(world.time)!r})"))
        if not world.overtime and world.time < self.game_end:
            wake = min(wake, self.game_end)  # a tie's overtime moves the end (deliverable orders)
        self._idle_until = math.inf if wake >= NEVER else wake
        return None

    def not_news(self) -> frozenset[str]:
        """TaskAgent.not_news, and teammates' messages while the robot runs a skill,
        a prepare or waits on a machine or the clock: the board they change is read
        by its lock waits and its rules only, and folded in before its task goes on
        (`fold`), in the order it was told."""
        kinds = super().not_news()
        running = self._tasks.get(self.robot)
        action = running.action if running is not None else None
        if isinstance(action, (Skill, Prepare)) or (
            isinstance(action, WaitUntil) and not isinstance(action, BoardWait)
        ):
            return kinds | TEAM_KINDS
        return kinds

    def sleep_until(self) -> float:
        """Until when this robot needs no call without news (`Agent.sleep_until`).

        A claim made this step is decided in the next one, so it asks for that;
        an idle robot (the rules chose nothing) sleeps until the next instant a
        rule's time condition can change (`next-wake` in tasks.clp: an order's
        time coming, a cooldown or avoidance ending, a retry's pause) — anything
        else that could change its mind (orders, machines, teammates' messages)
        is news; a running task answers as the task runtime does.
        """
        world = self.world
        if world is None or not world.running:
            return 0.0
        if any(sent >= self._step_no for sent in self._pending_claims.values()):
            return 0.0
        if self._tasks.get(self.robot) is None:
            return self._idle_until
        return super().sleep_until()

    def task_failed(self, robot: str, error: BaseException) -> None:
        fact = self._running
        reason = str(error)
        if fact is not None and fact.template.name == "execute" and "dropped" in reason:
            machine = str(fact["machine"]) or f"{self.prefix}-DS"
            if self._state(machine) == "PREPARED":
                self.left_prepared = machine
        if fact is not None and fact.template.name in ("stock", "fill"):
            self.env.find_template("avoid").assert_fact(
                machine=str(fact["machine"]), until=self.now + CHORE_AVOID
            )
        self._finish(False, reason)

    def _finish(self, ok: bool, reason: str = "") -> None:
        fact, self._running = self._running, None
        if fact is None:
            return
        name = fact.template.name
        if name == "execute":
            self.env.find_template("step-result").assert_fact(
                task=fact["task"],
                seq=fact["seq"],
                ok=clips.Symbol("TRUE" if ok else "FALSE"),
                reason=self._explain(reason),
            )
        if not ok:
            log.debug("%s %.0f: %s failed: %s", self.robot, self.now, fact, reason)
        fact.retract()

    def _explain(self, reason: str) -> str:
        """The failure as the rules read it: a side taken by the other team says so."""
        marker = "is occupied by "
        if marker in reason:
            other = reason.split(marker, 1)[1].split()[0]
            if not other.startswith(f"{self.prefix}-"):
                return f"{reason} (the other team)"
        return reason

    def _execute(self, fact: Any) -> Task:
        name = fact.template.name
        if name == "enter":
            yield from self._enter()
        elif name == "dispose":
            yield from self._dispose()
        elif name == "clear":
            yield from self._clear(str(fact["machine"]))
        elif name == "flush":
            yield from self._flush(str(fact["machine"]))
        elif name == "stock":
            yield from self._stock(str(fact["machine"]))
        elif name == "fill":
            yield from self._fill(str(fact["machine"]))
        else:
            action = str(fact["action"])
            machine = str(fact["machine"])
            param = fact["param"]
            count = int(fact["count"])
            runner = getattr(self, "_do_" + action.replace("-", "_"))
            yield from runner(machine, param, count)
        self._finish(True)

    # ---- small tasks ---------------------------------------------------------------
    def _goto(self, place: str) -> Skill:
        return Skill(self.robot, f'ppgoto{{place="{place}"}}')

    def _state(self, machine: str) -> str:
        assert self.world is not None
        return self.world.machine_state(machine)

    def _step_aside(self, here: str) -> Task:
        yield self._goto(self.paths.aside(here))

    def _enter(self) -> Task:
        assert self.world is not None
        yield Skill(
            self.robot,
            f'drive_into_field{{team="{self.world.color}", '
            f"wait={ENTRY_SPACING * (self.number - 1):.1f}}}",
        )

    def _off_the_side(self) -> Task:
        """Before a wait: leave a machine side or the entry, which hold one robot."""
        assert self.world is not None
        here = self.world.robots[self.robot].location
        if here in self.exclusive:
            yield self._goto(self.paths.aside(here))

    def _lock(self, machine: str) -> Task:
        """Wait in line for a machine of the team (a claim on the team channel)."""
        if not self._holds(machine):
            if self.number not in self.board.claims.get(machine, {}):
                self._claim(machine)
            yield from self._off_the_side()
            yield BoardWait(
                lambda w: self._holds(machine),
                timeout=LOCK_TIMEOUT,
                what=f"the {machine} lock",
                wakes=math.inf,  # a teammate's release is news (sleep_until: undecided claims)
                machines=(),
            )

    def _try_lock(self, resource: str) -> Generator[Any, Any, bool]:
        """Claim `resource` once, without waiting in line: whether the claim won.

        For chores (stock, fill): when a teammate holds or wins the resource, the
        chore is not worth waiting for.
        """
        if self._holds(resource):
            return True
        if self.board.claims.get(resource):
            return False
        self._claim(resource)
        yield BoardWait(
            lambda w: self._pending_claims.get(resource, self._step_no) < self._step_no,
            timeout=CHORE_CLAIM_TIMEOUT,
            what=f"the {resource} claim",
            wakes=math.inf,  # decided by the next step, which sleep_until asks for
            machines=(),
        )
        if self.board.holder(resource) == self.number:
            return True
        self._release(resource)
        return False

    def _grab(self, skill: str) -> Task:
        for attempt in range(GRAB_TRIES):
            try:
                yield Skill(self.robot, skill)
                return
            except ActionFailed as failure:
                if "missed" not in str(failure) or attempt == GRAB_TRIES - 1:
                    raise

    def _wait_output(self, machine: str) -> Task:
        if self._state(machine) not in ("READY-AT-OUTPUT", "BROKEN"):
            yield from self._off_the_side()
        yield WaitUntil(
            lambda w: w.machine_state(machine) in ("READY-AT-OUTPUT", "BROKEN"),
            timeout=PROCESS_TIMEOUT,
            what=f"{machine} to finish",
            wakes=math.inf,
            machines=(machine,),
        )
        if self._state(machine) == "BROKEN":
            raise ActionFailed(f"{machine} broke with our piece")

    def _holding(self) -> bool:
        assert self.world is not None
        info = self.world.robots.get(self.robot)
        return bool(info and info.holding)

    def _fetch_base(self, color: str) -> Task:
        bs = f"{self.prefix}-BS"
        if self._holding():
            # A grab would fail with the BS's new base left at its output, where it
            # blocks every later prepare of the BS.
            raise ActionFailed(f"{self.robot} holds a piece already")
        yield from self._lock(bs)
        try:
            if self._state(bs) == "READY-AT-OUTPUT":
                # A base nobody took (a grab that failed): clear it, or the BS stays blocked.
                yield self._goto(f"{bs}-O")
                yield from self._grab(f'get_product_from{{place="{bs}", side="output"}}')
                yield from self._dispose()
            yield self._goto(f"{bs}-O")
            yield Prepare(
                bs,
                {"side": "OUTPUT", "color": color},
                accepted=frozenset({"PROCESSING", "PROCESSED", "READY-AT-OUTPUT"}),
            )
            yield WaitUntil(
                lambda w: w.machine_state(bs) == "READY-AT-OUTPUT",
                timeout=30.0,
                what=bs,
                wakes=math.inf,
                machines=(bs,),
            )
            yield from self._grab(f'get_product_from{{place="{bs}", side="output"}}')
        finally:
            self._release(bs)

    def _slide_with_room(self) -> str | None:
        assert self.world is not None
        here = self.world.robots[self.robot].location
        options = [
            (self.paths.distance(here, f"{rs}-I"), rs)
            for rs, bases in self.board.slide.items()
            if bases < self.max_slide and self._state(rs) not in ("BROKEN", "DOWN", "")
        ]
        return min(options)[1] if options else None

    def _put_on_slide(self, rs: str) -> Task:
        yield self._goto(f"{rs}-I")
        if self.board.slide.get(rs, 0) >= self.max_slide or self._state(rs) == "BROKEN":
            raise ActionFailed(f"the slide of {rs} cannot take a base now")
        yield Skill(self.robot, f'bring_product_to{{place="{rs}", side="input", slide=true}}')
        self._set_slide(rs, self.board.slide.get(rs, 0) + 1)

    def _dispose(self) -> Task:
        """A piece no task needs: onto a slide with room (+2 points), else dropped."""
        rs = self._slide_with_room()
        if rs is not None:
            try:
                yield from self._put_on_slide(rs)
                return
            except ActionFailed:
                pass
        assert self.world is not None
        if self.world.robots[self.robot].holding:
            yield Skill(self.robot, 'ax12gripper{command="OPEN"}')

    def _clear(self, machine: str) -> Task:
        """Take our abandoned piece off `machine` so that it can work again."""
        self.piece_at = ""
        if self._state(machine) in ("BROKEN", "IDLE", "DOWN"):
            return
        yield from self._lock(machine)
        try:
            yield from self._wait_output(machine)
            yield from self._grab(f'get_product_from{{place="{machine}", side="output"}}')
        finally:
            self._release(machine)
        yield from self._dispose()

    def _flush(self, machine: str) -> Task:
        """Feed a spare base into `machine`, which our dropped put left PREPARED."""
        self.left_prepared = ""
        if self._state(machine) != "PREPARED":
            return
        yield from self._fetch_base("BASE_RED")
        yield from self._lock(machine)
        try:
            yield self._goto(f"{machine}-I")
            if self._state(machine) != "PREPARED":
                raise ActionFailed(f"{machine} is no longer prepared")
            yield Skill(self.robot, f'bring_product_to{{place="{machine}", side="input"}}')
            if machine in self.board.caps:
                self._set_cap(machine, False)  # the spare base took the buffered cap
            if not machine.endswith("-DS"):
                yield from self._wait_output(machine)
                yield from self._grab(f'get_product_from{{place="{machine}", side="output"}}')
        finally:
            self._release(machine)
        yield from self._dispose()

    # ---- the steps of a product (tasks.clp) ---------------------------------------------
    def _do_feed(self, rs: str, _param: Any, need: int) -> Task:
        """Bring bases onto the slide until `need` of them are ours, then reserve them."""
        if self._holding() and self.board.slide.get(rs, 0) < self.max_slide:
            yield from self._put_on_slide(rs)  # the base of a feed that was interrupted
        for _ in range(need + 1):
            if self.board.available(rs) >= need:
                break
            if self.board.slide.get(rs, 0) >= self.max_slide:
                raise ActionFailed(f"the slide of {rs} is full with teammates' bases")
            yield from self._fetch_base("BASE_RED")
            yield from self._put_on_slide(rs)
        if self.board.available(rs) < need:
            raise ActionFailed(f"not enough bases on the slide of {rs}")
        self._reserve(rs, need)

    def _do_buffer_cap(self, cs: str, _param: Any, _count: int) -> Task:
        """Buffer a cap at `cs` from a shelf carrier; the CS stays ours until the mount."""
        yield from self._lock(cs)
        if self.board.caps.get(cs):
            return  # a cap is buffered already (stocked, or a teammate's abandoned one)
        yield from self._retrieve_cap(cs)
        yield from self._dispose()

    def _stock(self, cs: str) -> Task:
        """Buffer a cap at `cs` for the next product there; the CS is free again after."""
        if not (yield from self._try_lock(cs)):
            return
        try:
            if self.board.caps.get(cs) or self._state(cs) not in FREE_STATES:
                return
            yield from self._retrieve_cap(cs)
        finally:
            self._release(cs)
        yield from self._dispose()

    def _fill(self, rs: str) -> Task:
        """One base onto the slide of `rs` (one teammate fills a slide at a time)."""
        key = f"{rs}-fill"
        if not (yield from self._try_lock(key)):
            return
        try:
            if self.board.slide.get(rs, 0) >= self.max_slide:
                return
            yield from self._fetch_base("BASE_RED")
            yield from self._put_on_slide(rs)
        finally:
            self._release(key)

    def _retrieve_cap(self, cs: str) -> Task:
        """Take a carrier from the shelf of `cs`, retrieve its cap, hold the carrier after."""
        spots = list(SHELF_SPOTS)
        while True:
            spot = spots[0]
            try:
                yield from self._grab(f'get_product_from{{place="{cs}", shelf="{spot}"}}')
                break
            except ActionFailed as failure:
                if "empty" not in str(failure) or len(spots) == 1:
                    raise
                spots.pop(0)
        yield Prepare(cs, {"operation": "RETRIEVE_CAP"}, timeout=60.0)
        yield Skill(self.robot, f'bring_product_to{{place="{cs}", side="input"}}')
        yield from self._wait_output(cs)
        self._set_cap(cs, True)
        yield from self._grab(f'get_product_from{{place="{cs}", side="output"}}')

    def _do_get_base(self, _machine: str, color: Any, _count: int) -> Task:
        yield from self._fetch_base(str(color))

    def _do_ring(self, rs: str, color: Any, bases: int) -> Task:
        yield from self._lock(rs)
        yield self._goto(f"{rs}-I")
        yield Prepare(rs, {"ring_color": str(color)}, timeout=60.0)
        yield Skill(self.robot, f'bring_product_to{{place="{rs}", side="input"}}')
        self.piece_at = rs
        if bases:
            self._set_slide(rs, self.board.slide.get(rs, 0) - bases)
            self._reserve(rs, max(self.board.reserved.get(rs, {}).get(self.number, 0) - bases, 0))

    def _do_pickup(self, machine: str, _param: Any, _count: int) -> Task:
        yield from self._wait_output(machine)
        yield from self._grab(f'get_product_from{{place="{machine}", side="output"}}')
        self.piece_at = ""
        self._release(machine)

    def _do_mount_cap(self, cs: str, _param: Any, _count: int) -> Task:
        yield from self._lock(cs)
        if not self.board.caps.get(cs):
            raise ActionFailed(f"no cap buffered at {cs}")
        yield self._goto(f"{cs}-I")
        yield Prepare(cs, {"operation": "MOUNT_CAP"}, timeout=60.0)
        yield Skill(self.robot, f'bring_product_to{{place="{cs}", side="input"}}')
        self.piece_at = cs
        self._set_cap(cs, False)
        yield from self._wait_output(cs)
        yield from self._grab(f'get_product_from{{place="{cs}", side="output"}}')
        self.piece_at = ""
        self._release(cs)

    def _do_deliver(self, _machine: str, gate: Any, _count: int) -> Task:
        ds = f"{self.prefix}-DS"
        task = self._current_order()
        if task is not None:
            begin = float(task.delivery_period_begin) - self.timing.ds_min
            if self.now < begin:
                yield self._goto(self.paths.aside(f"{ds}-I"))
                yield WaitUntil(
                    lambda w: w.time >= begin,
                    what="the delivery window",
                    wakes=begin,
                    machines=(),
                )
        yield from self._lock(ds)
        try:
            yield self._goto(f"{ds}-I")
            yield Prepare(ds, {"gate": int(gate)}, timeout=60.0)
            yield Skill(self.robot, f'bring_product_to{{place="{ds}", side="input"}}')
        finally:
            self._release(ds)

    def _current_order(self) -> Any:
        assert self.world is not None
        for fact in self._find_all("task", "(eq ?f:state ACTIVE)"):
            return self.world.orders.get(int(fact["order"]))
        return None
