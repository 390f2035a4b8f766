"""One client connection of the refbox: its identity, lockstep state and output.

`Client` holds what the refbox knows of one connection (role, team and robot
once it said hello, its sync state in lockstep, requests deferred to the end
of the step) and batches what is sent to it: messages queued while the
refbox runs without waiting go out in one write (`flush`); a client that
lets `MAX_WRITE_BUFFER` bytes pile up unread is dropped. `_Round` is one
lockstep round's wait for the syncs of its clients. Created and used by
`sim_ctrl.refbox.server.RefboxServer` and its clock (`clock.py`).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.sleep import Inbox
from sim_ctrl.protocol.vocabulary import Team
from sim_ctrl.protocol.wire import encode
from sim_ctrl.refbox.guard import TokenBucket

log = logging.getLogger(__name__)

MAX_WRITE_BUFFER = 16 * 1024 * 1024
"""A client that lets this much output pile up unread is dropped (bytes)."""


def _end(done: asyncio.Future[None]) -> None:
    if not done.done():
        done.set_result(None)


@dataclass(eq=False)
class _Round:
    """The clients a lockstep round still waits for; `over(False)` is called
    when none is left, `over(True)` when its time is up (clock.py)."""

    pending: set[Client]
    over: Callable[[bool], None]


@dataclass(eq=False)
class Client:
    """One connection to the refbox: who it is (after hello), where its lockstep
    round stands, and its output, written in batches."""

    transport: asyncio.WriteTransport
    peer: str
    bucket: TokenBucket
    source: str = ""
    """The peer's address without the port: what failed hellos are counted by."""
    role: str = ""
    team: Team | None = None
    robot: str = ""
    sync_until: float = -1.0
    inbox: Inbox = field(default_factory=Inbox)
    """What the client sleeps through (sync's sleep_until and not_news) and holds
    back for it meanwhile; each connection sleeps on its own."""
    sleep_said: tuple[Any, Any] = (None, None)
    """`not_news` and `news_machines` of the client's last valid sync, as it said
    them (`inbox` holds them parsed)."""
    answers: list[dict[str, Any]] = field(default_factory=list)
    """Answers to the requests applied at the end of a lockstep step, for the
    client's next round (its inbox decides whether they wake it)."""
    follow: bool = True
    """A controller that follows the game (game_state, points); run-game does not."""
    awaiting_sync: bool = False
    waited_in: _Round | None = None
    """The lockstep round waiting for this client's sync, if any."""
    synced_at: float = 0.0
    """Event-loop time of the client's last sync (for its team's chess clock)."""
    skipped_steps: int = 0
    missed: int = 0
    """Steps waited for in vain in a row (a sync resets it; other messages do not)."""
    missed_since: float = 0.0
    """Game time of the first of the `missed` steps."""
    unresponsive: bool = False
    """Not waited for in lockstep: `missed` reached max_skipped_steps and the
    client has sent nothing since."""
    deferred: list[dict[str, Any]] = field(default_factory=list)
    closed: bool = False
    hello_timer: asyncio.TimerHandle | None = None
    accepted_at: float = 0.0
    """Event-loop time of the accept."""
    outbox: list[bytes] = field(default_factory=list)
    """Encoded messages not yet written: everything sent while the refbox runs
    without waiting (a round's news and step, a batch of answers) goes out in
    one write when it next waits (`flush`, scheduled by the first `send`)."""

    def send(self, message: dict[str, Any]) -> None:
        if self.closed:
            return
        self.send_encoded(self.encode(message))

    def encode(self, message: dict[str, Any]) -> bytes:
        try:
            return encode(message)
        except (ValueError, TypeError, RecursionError) as error:
            # Only a bug can get here (ids and values are checked on the way in);
            # the client still gets an answer it can parse.
            log.error("cannot encode a message for %s: %s", self.peer, error)
            request_id = message.get("id") if msg.valid_id(message.get("id")) else None
            return encode(msg.error(request_id, msg.INTERNAL_ERROR, "internal error"))

    def send_encoded(self, data: bytes) -> None:
        if self.closed:
            return
        if not self.outbox:
            asyncio.get_running_loop().call_soon(self.flush)
        self.outbox.append(data)

    def write_now(self, data: list[bytes]) -> None:
        """Queue `data` after what is waiting and write it all now, in one write
        (a lockstep round's news and step: the refbox waits for the sync next)."""
        if self.closed:
            return
        self.outbox.extend(data)
        self.flush()

    def flush(self) -> None:
        if self.closed or not self.outbox:
            self.outbox.clear()
            return
        if self.transport.get_write_buffer_size() > MAX_WRITE_BUFFER:
            log.warning("%s does not read its messages; dropping it", self.peer)
            self.abort()
            return
        data = b"".join(self.outbox)
        self.outbox.clear()
        self.transport.write(data)

    def close(self) -> None:
        if not self.closed:
            self.flush()
            self.closed = True
            self.settle()
            if self.hello_timer is not None:
                self.hello_timer.cancel()
            self.transport.close()

    def settle(self) -> None:
        """The client synced or is gone: its round need not wait for it."""
        waited_in, self.waited_in = self.waited_in, None
        if waited_in is not None:
            waited_in.pending.discard(self)
            if not waited_in.pending:
                waited_in.over(False)

    def abort(self) -> None:
        """Close now, discarding unsent output: a graceful close would wait for a
        client that does not read forever, and leak its socket."""
        self.outbox.clear()
        self.close()
        self.transport.abort()
