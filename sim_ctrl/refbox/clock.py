"""The refbox's clock: lockstep rounds with the chess clock, or realtime.

In lockstep (`_run_lockstep`, run on by `_advance` from the callback that
completes a round: the last sync read, or the round's timer) each game
instant sends every team its news and a step (`_flush`), waits for the
syncs of the clients due (at most
`step_timeout`, at most what is left of each team's `wait_budget`: the
chess clock), counts the steps skipped, marks a client that skipped
`max_skipped_steps` in a row unresponsive (and its team TIMEOUT when all its
clients are), applies the step's deferred requests in team order and moves
on to the next instant. In realtime (`_run_realtime`) game time follows the
wall clock times `time_scale`. A mixin of `sim_ctrl.refbox.server.RefboxServer`,
which holds the state it uses.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.vocabulary import AgentStatus, GamePhase, Team
from sim_ctrl.protocol.wire import encode
from sim_ctrl.refbox.client import Client, _end, _Round

if TYPE_CHECKING:
    from sim_ctrl.refbox.settings import RefboxSettings
    from sim_ctrl.sim.game import Game

log = logging.getLogger(__name__)

STEP = "step"
YIELD_SECONDS = 0.001
"""Wall seconds a lockstep game with every team connected runs on at most
without letting the event loop run (instants nobody is waited at: every
client asleep, unresponsive or gone)."""
LAST_SYNC_SECONDS = 0.5
"""Wall seconds the refbox waits at most for the answers to the game's last step."""
CLOCK_RESOLUTION = time.get_clock_info("monotonic").resolution
"""How early the event loop may run a timer (seconds)."""

# Where `Clock._advance` goes on from (`_Lockstep`).
_INSTANT = 0  # a new game instant
_ROUND = 1  # the next round of this instant
_FINISH = 2  # the round's wait is over
_YIELDED = 3  # the event loop ran once: on to the next instant
_NEXT = 4  # on to the next instant
_OVER = 5  # a stage of the round's wait is over (its syncs are in, or its time is up)


@dataclass(eq=False)
class _Lockstep:
    """Where the lockstep game stands between two calls of `Clock._advance`."""

    over: asyncio.Future[None]
    """Done when the game is over (or `_advance` raised)."""
    yield_at: float
    """Event-loop time after which the game lets the loop run (YIELD_SECONDS)."""
    rounds: int = 0
    """Rounds at this instant so far."""
    waited: bool = False
    """Whether a round of this instant waited for somebody."""
    due: list[Client] = field(default_factory=list)
    """The running round's clients due to sync."""
    waiting: list[Client] = field(default_factory=list)
    """Those of them waited for (not unresponsive, clock left)."""
    pending: set[Client] = field(default_factory=set)
    """Those waited for in the current stage of the round."""
    teams: set[Team | None] = field(default_factory=set)
    """Their teams (whose clocks the stage charges)."""
    started: float = 0.0
    """Event-loop time the round's wait began."""
    round_start: float = 0.0
    """Event-loop time the current stage began."""


class Clock:
    """The game's time, lockstep or realtime (mixed into RefboxServer)."""

    if TYPE_CHECKING:
        settings: RefboxSettings
        game: Game
        clients: list[Client]
        _loop: asyncio.AbstractEventLoop | None
        _t0: float
        _wake: asyncio.Event
        _clock_used: dict[Team, float]
        _clock_spent_at: dict[Team, float]
        _round: _Round | None
        _round_deadline: float
        _round_timer: asyncio.TimerHandle | None
        _lockstep: _Lockstep | None
        _teams_complete: bool
        _reading: bool

        def _tell_controllers(self) -> None: ...
        def _drop(self, client: Client) -> None: ...
        def _deliver_team_message(self, client: Client, message: dict[str, Any]) -> None: ...
        def _handle_safely(self, team: Team, request: dict[str, Any]) -> dict[str, Any] | None: ...

    async def _run_lockstep(self) -> None:
        """Play the game in lockstep: `_advance` runs it on whenever it can (here
        first, then from the callback that completes a round: the sync that reads
        last, the round's timer) until it is over."""
        assert self._loop is not None
        loop = self._loop
        state = _Lockstep(loop.create_future(), loop.time() + YIELD_SECONDS)
        self._lockstep = state
        try:
            self._advance(_INSTANT)
            await state.over
        finally:
            self._lockstep = None
            if self._round is not None and self._round.over == self._round_ended:
                self._drop_round()

    def _advance(self, stage: int) -> None:
        """Run the lockstep game on from `stage` until it must wait: for the syncs
        of a round (`_wait_stage`), or for one pass of the event loop (`call_soon`);
        when it is over, or anything raised, `_run_lockstep` gets to know."""
        state = self._lockstep
        if state is None or state.over.done():
            return
        try:
            if self._run_on(state, stage):
                state.over.set_result(None)
        except Exception as error:  # a bug: the game's task raises it, as it always did
            if not state.over.done():
                state.over.set_exception(error)

    def _run_on(self, state: _Lockstep, stage: int) -> bool:
        """`_advance`'s loop: each game instant sends every team its news and a
        step, waits for the syncs of the clients due and applies the step's
        requests, up to max_rounds_per_instant rounds, then moves on to the next
        instant. Return True when the game is over, False when it waits."""
        game = self.game
        loop = self._loop
        assert loop is not None
        max_rounds = game.config.max_rounds_per_instant
        while True:
            if stage == _INSTANT:
                if game.phase is GamePhase.POST_GAME:
                    return True
                state.rounds, state.waited = 0, False
                stage = _ROUND
            if stage == _OVER:
                if self._charges(state):
                    return False
                stage = _FINISH
            if stage == _FINISH:
                self._finish_round(state)
                state.rounds += 1
                stage = _ROUND
            if stage == _ROUND:
                due = self._flush(wait=True) if state.rounds < max_rounds else []
                if due:
                    state.due = due
                    waiting = [
                        c
                        for c in due
                        if not c.closed and not c.unresponsive and self._clock_left(c.team) > 0
                    ]
                    state.waiting = waiting
                    if waiting:
                        state.waited = True
                        pending = {c for c in waiting if c.awaiting_sync}
                        if not pending:  # all synced already: still let the loop run
                            loop.call_soon(self._advance, _FINISH)
                            return False
                        state.started = loop.time()
                        if self._wait_stage(state, pending, state.started):
                            return False
                    stage = _FINISH
                    continue
                if state.waited:
                    state.yield_at = loop.time() + YIELD_SECONDS
                elif loop.time() >= state.yield_at or self._may_join():
                    # Nothing awaited, so nothing let the event loop run: let it accept
                    # late connections and read what clients sent. Once every team is
                    # there, not at each such instant: they are many (all agents asleep),
                    # and a loop iteration is not free.
                    loop.call_soon(self._advance, _YIELDED)
                    return False
                stage = _NEXT
            if stage == _YIELDED:
                state.yield_at = loop.time() + YIELD_SECONDS
                stage = _NEXT
            if stage == _NEXT:
                if not game.engine.run_instant():
                    return True
                stage = _INSTANT

    def _may_join(self) -> bool:
        """Whether a team had no open client or a connection awaited its hello at
        the last `_flush` (nothing ran since, at this instant): then the game must
        not run ahead of the clients still coming."""
        return not self._teams_complete

    def _finish_round(self, state: _Lockstep) -> None:
        """The round's wait is over: count a skipped step for each due client that
        did not sync (a missed one for those waited for), apply the step's
        requests and run what they made due."""
        for client in state.due:
            if client.awaiting_sync and not client.closed:
                client.awaiting_sync = False
                client.skipped_steps += 1
                if client in state.waiting:
                    self._missed(client)
        state.due = state.waiting = []
        self._apply_deferred()
        self.game.engine.run_due()

    def _wait_stage(self, state: _Lockstep, pending: set[Client], round_start: float) -> bool:
        """Wait for the pending clients, at most what is left of step_timeout since
        the round began and at most what is left on each team's chess clock.
        Return False when nothing is left to wait (the round is over)."""
        teams = {c.team for c in pending}
        limit = self.settings.step_timeout - (round_start - state.started)
        for team in teams:
            limit = min(limit, self._clock_left(team))
        if limit <= 0:
            return False
        state.pending, state.teams, state.round_start = pending, teams, round_start
        self._arm_round(_Round(set(pending), self._round_ended), limit)
        return True

    def _round_ended(self, expired: bool) -> None:
        """`_Round.over` of a lockstep round: its clients synced (or are gone), or
        its time is up. A timer goes on with the game at once; a sync read from a
        connection once the connection's lines are all handled
        (`_input_done`); anything else (a connection closing) in the next pass."""
        if expired:
            self._round_over()
        elif not self._reading:
            assert self._loop is not None
            self._loop.call_soon(self._input_done)

    def _input_done(self) -> None:
        """A connection's lines are handled: if they completed the round, go on."""
        round_ = self._round
        if round_ is not None and not round_.pending and round_.over == self._round_ended:
            self._round_over()

    def _round_over(self) -> None:
        """The running stage of the round is over: go on (`_charges`)."""
        self._drop_round()
        self._advance(_OVER)

    def _charges(self, state: _Lockstep) -> bool:
        """Charge each team the time until its last client synced (a team whose
        clock ran out is not waited for again: it plays on at whatever speed it
        answers); wait the rest of the step timeout for the other teams' clients
        still pending (with two teams, two stages at most): return whether it
        waits again (else the round is over)."""
        loop = self._loop
        assert loop is not None
        now = loop.time()
        pending, round_start = state.pending, state.round_start
        for team in state.teams:
            finished = 0.0
            for c in pending:
                if c.team is team:
                    if c.awaiting_sync and not c.closed:
                        finished = now
                        break
                    finished = max(finished, c.synced_at)
            self._charge(team, max(0.0, min(finished, now) - round_start))
        pending = {
            c for c in pending if c.awaiting_sync and not c.closed and self._clock_left(c.team) > 0
        }
        if pending and self._wait_stage(state, pending, now):
            return True
        state.pending = set()
        return False

    def _arm_round(self, round_: _Round, seconds: float) -> None:
        """Wait for the clients of `round_`, at most `seconds`. No timer of its own:
        rounds are many and short, so one timer (`_round_timer`) serves them all,
        moved on to the running round's deadline whenever it goes off before it."""
        loop = self._loop
        assert loop is not None
        for client in round_.pending:
            client.waited_in = round_
        deadline = loop.time() + seconds
        self._round, self._round_deadline = round_, deadline
        timer = self._round_timer
        if timer is None or timer.when() > deadline:
            if timer is not None:
                timer.cancel()
            self._round_timer = loop.call_at(deadline, self._round_timeout)

    def _drop_round(self) -> None:
        """The running round is over: nobody is waited in it any more."""
        round_, self._round = self._round, None
        if round_ is not None:
            for client in round_.pending:
                client.waited_in = None

    async def _wait_round(self, pending: set[Client], seconds: float) -> None:
        """Wait until every client in `pending` synced (or closed), at most `seconds`."""
        loop = self._loop
        assert loop is not None
        done: asyncio.Future[None] = loop.create_future()
        self._arm_round(_Round(set(pending), lambda expired: _end(done)), seconds)
        try:
            await done
        finally:
            self._drop_round()

    def _round_timeout(self) -> None:
        """The round timer went off: end the running round if its deadline came
        (the loop runs a timer up to its clock resolution early), else wait on."""
        loop = self._loop
        assert loop is not None
        self._round_timer = None
        if self._round is None:
            return
        if loop.time() + CLOCK_RESOLUTION >= self._round_deadline:
            self._round.over(True)
        else:
            self._round_timer = loop.call_at(self._round_deadline, self._round_timeout)

    def _stop_round_timer(self) -> None:
        if self._round_timer is not None:
            self._round_timer.cancel()
            self._round_timer = None

    async def _last_syncs(self, due: list[Client]) -> None:
        """Give the clients a moment to answer the last step (the game is over,
        nothing is counted): a connection closed before its sync was read
        would be reset, and the client could lose the last messages."""
        pending = {c for c in due if c.awaiting_sync and not c.closed and not c.unresponsive}
        if pending:
            await self._wait_round(pending, min(self.settings.step_timeout, LAST_SYNC_SECONDS))
        for client in due:
            client.awaiting_sync = False

    def _clock_left(self, team: Team | None) -> float:
        """Wall seconds of waiting left on the team's chess clock (wait_budget)."""
        if team is None:
            return 0.0
        return self.settings.wait_budget - self._clock_used.get(team, 0.0)

    def _charge(self, team: Team | None, seconds: float) -> None:
        if team is None:
            return
        self._clock_used[team] = self._clock_used.get(team, 0.0) + seconds
        if self._clock_left(team) <= 0 and team not in self._clock_spent_at:
            self._clock_spent_at[team] = self.game.now
            log.warning(
                "%s used up its waiting budget of %g s at game time %.1f: not waiting for it",
                team,
                self.settings.wait_budget,
                self.game.now,
            )
            self.game.log_event(
                "wait_budget_spent", team=str(team), budget=self.settings.wait_budget
            )

    def _missed(self, client: Client) -> None:
        """A step was waited for in vain: after max_skipped_steps in a row (a sync
        resets the count, other messages do not: a client back without syncing
        is given one step), stop waiting for the client."""
        if client.missed == 0:
            client.missed_since = self.game.now
        client.missed += 1
        if client.missed >= self.settings.max_skipped_steps and not client.unresponsive:
            client.unresponsive = True
            log.warning(
                "%s (%s) skipped %d steps in a row: not waiting for it until it sends again",
                client.peer,
                client.team,
                client.missed,
            )
            self._check_timeout(client.team)

    def _check_timeout(self, team: Team | None) -> None:
        """Record the team as TIMEOUT once all its open clients are unresponsive."""
        if team is None or self.game.phase is not GamePhase.PRODUCTION:
            return
        clients = [c for c in self.clients if c.team is team and not c.closed]
        if not clients or not all(c.unresponsive for c in clients):
            return
        record = self.game.agents.get(team)
        if record is not None and record.status is AgentStatus.OK:
            since = max(c.missed_since for c in clients)
            record.status = AgentStatus.TIMEOUT
            record.message = (
                f"unresponsive since {since:.1f} s: did not sync within the step timeout "
                f"{self.settings.max_skipped_steps}x in a row"
            )
            self.game.log_event(
                "agent_status", team=str(team), status=str(record.status), message=record.message
            )

    def _apply_deferred(self) -> None:
        """Apply the step's game-changing requests: cyan's, then magenta's."""
        clients = self.clients
        for client in clients:
            if client.deferred or client.closed:
                break
        else:
            return  # most steps: nothing deferred, nobody gone
        for team in self.game.teams:
            for client in clients:
                if client.team is not team:
                    continue
                requests, client.deferred = client.deferred, []
                for request in requests:
                    if request.get("method") == msg.SEND_TEAM_MESSAGE:
                        self._deliver_team_message(client, request)
                        continue
                    response = self._handle_safely(team, request)
                    if response is not None:
                        client.answers.append(response)  # with its next round (_flush)
        if any(c.closed for c in self.clients):
            for client in [c for c in self.clients if c.closed]:
                self._drop(client)

    def _game_time_now(self) -> float:
        assert self._loop is not None
        return (self._loop.time() - self._t0) * self.settings.time_scale

    async def _run_realtime(self) -> None:
        game = self.game
        while game.phase is not GamePhase.POST_GAME:
            self._advance_realtime()
            if game.phase is GamePhase.POST_GAME:
                break
            next_time = game.engine.next_time()
            delay = 1.0 if next_time is None else (next_time - game.now) / self.settings.time_scale
            self._wake.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), max(delay, 0.0))

    def _advance_realtime(self) -> None:
        game = self.game
        target = self._game_time_now()
        while game.phase is not GamePhase.POST_GAME:
            next_time = game.engine.next_time()
            if next_time is None or next_time > target:
                break
            game.engine.run_instant()
            self._flush(wait=False)
        if game.phase is not GamePhase.POST_GAME:
            game.engine.run_until(target)

    def _flush(self, wait: bool) -> list[Client]:
        """Send each due client its news and a step; return the clients due to sync.

        Each connection sleeps on its own (`Client.inbox`, as `Game.step_agents`
        does for an in-process agent): it is due when the round brings it news,
        or anything once its sleep_until has passed; what it sleeps through is
        held back for its next round."""
        due = []
        game = self.game
        now = game.now
        step = b""
        # The open clients of each team, in one pass; whether a connection awaits
        # its hello or a team has nobody (`_may_join`).
        by_team: dict[Team, list[Client]] = {team: [] for team in game.teams}
        complete = True
        for c in self.clients:
            if not c.closed:
                if not c.role:
                    complete = False
                elif c.team is not None and c.team in by_team:
                    by_team[c.team].append(c)
        for team, clients in by_team.items():
            if not clients:
                complete = False
            answers = False
            for c in clients:
                if c.answers:
                    answers = True
                    break
            if not answers:
                if not game.has_news(team):
                    continue  # most instants: nothing at all for this team
                if game.sleep_through_tick(team, [c.inbox for c in clients]):
                    continue  # the tick alone, and all of them sleep
            messages = game.collect_messages(team)
            if not messages and not answers:
                continue
            encoded: list[bytes] | None = None
            # Encoded once for all, unless some client hears only part of it.
            mixed = any(m.get("method") == msg.TEAM_MESSAGE for m in messages)
            for client in clients:
                shared = client.role != "robot" and not mixed
                visible = messages if shared else self._visible(client, messages)
                if client.answers:
                    visible = [*client.answers, *visible]
                    client.answers = []
                batch = game.deliver(team, client.inbox, visible)
                if batch is None:
                    continue
                step = step or encode(msg.notification(STEP, {"game_time": round(now, 3)}))
                if visible is messages and len(batch) == len(messages):
                    if encoded is None:  # nothing held back or owed: the round as it is
                        encoded = [encode(message) for message in messages]
                        encoded.append(step)
                    data = encoded
                else:
                    data = [client.encode(m) for m in batch]
                    data.append(step)
                if wait and now >= client.sync_until:
                    client.awaiting_sync = True
                    due.append(client)
                    client.write_now(data)  # the sync is awaited next: write at once
                else:
                    for line in data:
                        client.send_encoded(line)
        self._teams_complete = complete
        self._tell_controllers()
        return due

    @staticmethod
    def _visible(client: Client, messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
        """A robot client hears the team's news but only its own robot's skills;
        nobody hears their own team messages."""
        me = client.robot or "central"
        return [
            m
            for m in messages
            if not (m.get("method") == msg.TEAM_MESSAGE and m["params"].get("from") == me)
            and (
                client.role != "robot"
                or m.get("method") != msg.SKILL_STATUS
                or m["params"].get("robot") == client.robot
            )
        ]
