"""The refbox's reading side of one TCP connection, as an asyncio Protocol.

`Connection.buffer_updated` splits the bytes into lines (`LineBuffer`, which
refuses over-long ones) and hands each line to the server at once, in the
same event-loop pass: no reader task, no future per read. When the lines
complete a lockstep round (the last sync it waited for), the game goes on
from here (`RefboxServer._input_done`): a round costs one event-loop pass.
What the stream reader did in its task is done here with the transport's own
flow control:

- a hello from a throttled source address waits (`HelloThrottle`): reading
  pauses, and the lines after it wait with it;
- when the client does not read what it is sent (the transport's buffer
  passed its high-water mark) reading pauses until the buffer drains or
  `DRAIN_SECONDS` passed, as `await writer.drain()` with a timeout did;
- end of stream or a connection error: the client is closed and the server
  told (`RefboxServer._gone`) once.

Created by `sim_ctrl.refbox.server.RefboxServer` (`loop.create_server`), one
per accepted connection; its `Client` (client.py) holds the identity and the
output.
"""

from __future__ import annotations

import asyncio
from typing import TYPE_CHECKING

from sim_ctrl.protocol.wire import LineBuffer, WireError

if TYPE_CHECKING:
    from sim_ctrl.refbox.client import Client
    from sim_ctrl.refbox.server import RefboxServer

DRAIN_SECONDS = 1.0
"""Wall seconds reading waits at most for a client that does not read its output."""


class Connection(asyncio.BufferedProtocol):
    """One accepted connection: lines in, to the server; flow control both ways.

    A buffered protocol: the transport reads into `read_buffer` (`recv_into`),
    one buffer shared by all connections of the server, since each read is
    handed on before the next; `sock.recv` would allocate (and with asyncio's
    256 KiB reads, map and unmap) a buffer per read.
    """

    def __init__(self, server: RefboxServer, read_buffer: memoryview):
        self.server = server
        self.read_buffer = read_buffer
        self.client: Client | None = None
        self.lines = LineBuffer(server.settings.max_line_bytes)
        self.transport: asyncio.Transport | None = None
        self.held: list[bytes | WireError] = []
        """Lines waiting behind a throttled hello."""
        self.holding = False
        self.write_paused = False
        self.drain_timer: asyncio.TimerHandle | None = None
        self.drain_waiters: list[asyncio.Future[None]] = []
        self.lost: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        """Done when the connection is closed and forgotten."""
        self.gone = False

    # -- asyncio.Protocol ------------------------------------------------------
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport
        if self.server._closing:
            transport.abort()  # accepted as the server closed: nobody would serve it
            return
        self.client = self.server._accepted(self, transport)

    def get_buffer(self, sizehint: int) -> memoryview:
        return self.read_buffer

    def buffer_updated(self, nbytes: int) -> None:
        client = self.client
        if client is None or client.closed:
            return
        items = self.lines.feed(self.read_buffer[:nbytes])
        if self.holding:
            self.held.extend(items)
            return
        self._handle(items, 0, throttle_first=True)

    def eof_received(self) -> bool:
        self._finish()
        return False  # the transport closes itself (after writing what is queued)

    def connection_lost(self, exc: Exception | None) -> None:
        self._finish()
        self._release_drain()
        if not self.lost.done():
            self.lost.set_result(None)

    def pause_writing(self) -> None:
        self.write_paused = True

    def resume_writing(self) -> None:
        self.write_paused = False
        self._release_drain()
        if self.drain_timer is not None:
            self.drain_timer.cancel()
            self.drain_timer = None
            self._resume_reading()

    # -- lines -------------------------------------------------------------------
    def _handle(self, items: list[bytes | WireError], start: int, throttle_first: bool) -> None:
        """Hand items[start:] to the server (`_handle_items`); then, if their sync
        completed a lockstep round, the game goes on at once (`_input_done`)."""
        server = self.server
        server._reading = True
        try:
            self._handle_items(items, start, throttle_first)
        finally:
            server._reading = False
            server._input_done()  # also when handling raised: a completed round goes on

    def _handle_items(
        self, items: list[bytes | WireError], start: int, throttle_first: bool
    ) -> None:
        """Hand items[start:] to the server, one by one; stop at a throttled hello
        (the rest waits for it) or when the client closed; then write the answers."""
        client = self.client
        assert client is not None and self.transport is not None
        server = self.server
        for index in range(start, len(items)):
            item = items[index]
            if client.unresponsive:  # any message: it is waited for again
                server._back(client)
            if not client.role and (throttle_first or index > start):
                delay = server.hello_throttle.delay(client.source, server._now())
                if delay:
                    self.holding = True
                    self.held = list(items[index:])
                    self.transport.pause_reading()
                    asyncio.get_running_loop().call_later(delay, self._after_delay)
                    client.flush()
                    return
            server._receive_safely(client, item)
            if client.closed:
                self._finish()
                return
        # Answers go out now.
        client.flush()
        if self.write_paused and not client.closed and self.drain_timer is None:
            # The client does not read: read nothing more from it for a while.
            self.transport.pause_reading()
            self.drain_timer = asyncio.get_running_loop().call_later(
                DRAIN_SECONDS, self._drain_timeout
            )

    def _after_delay(self) -> None:
        client = self.client
        held, self.held, self.holding = self.held, [], False
        if client is None or client.closed:
            return
        self._resume_reading()
        self._handle(held, 0, throttle_first=False)

    def _drain_timeout(self) -> None:
        self.drain_timer = None
        self._resume_reading()

    def _resume_reading(self) -> None:
        if (
            self.transport is not None
            and not self.holding
            and self.drain_timer is None
            and not self.transport.is_closing()
        ):
            self.transport.resume_reading()

    def _finish(self) -> None:
        """The connection ended (or the server closed the client): tell the server once."""
        if self.gone or self.client is None:
            return
        self.gone = True
        if self.drain_timer is not None:
            self.drain_timer.cancel()
            self.drain_timer = None
        self.client.close()
        self.server._gone(self.client)

    # -- output ------------------------------------------------------------------
    async def drain(self, seconds: float) -> None:
        """Wait until the transport wrote what it buffered below its low-water
        mark, at most `seconds` (at once when it is not over its high-water mark)."""
        if not self.write_paused or self.lost.done():
            return
        waiter: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self.drain_waiters.append(waiter)
        try:
            await asyncio.wait_for(asyncio.shield(waiter), seconds)
        except TimeoutError:
            pass
        finally:
            if waiter in self.drain_waiters:
                self.drain_waiters.remove(waiter)

    def _release_drain(self) -> None:
        waiters, self.drain_waiters = self.drain_waiters, []
        for waiter in waiters:
            if not waiter.done():
                waiter.set_result(None)

    def abort(self) -> None:
        if self.transport is not None:
            self.transport.abort()
