"""The client SDK's connection (`sim_ctrl.protocol.client.Connection`):
`receive_all` returns a whole round of messages from one read, keeps a
partial line for the next call, hands out the backlog first and returns []
once the refbox closed."""

from __future__ import annotations

import socket
import threading

from sim_ctrl.protocol.client import Connection


def connected() -> tuple[Connection, socket.socket]:
    with socket.create_server(("127.0.0.1", 0)) as server:
        accepted: list[socket.socket] = []
        thread = threading.Thread(target=lambda: accepted.append(server.accept()[0]))
        thread.start()
        connection = Connection("127.0.0.1", server.getsockname()[1], 5.0)
        thread.join(5.0)
    return connection, accepted[0]


def test_receive_all_gives_every_whole_message_and_keeps_the_partial_one() -> None:
    connection, peer = connected()
    try:
        peer.sendall(b'{"method": "a"}\r\n{"jsonrpc": "2.0", "method": "b"}\n{"meth')
        assert connection.receive_all() == [{"method": "a"}, {"method": "b"}]
        peer.sendall(b'od": "c"}\n')
        assert connection.receive_all() == [{"method": "c"}]
        connection.backlog.append({"method": "held"})
        peer.sendall(b'{"method": "d"}\n')
        assert connection.receive_all() == [{"method": "held"}]
        assert connection.receive_all() == [{"method": "d"}]
        peer.sendall(b'{"method": "e"}')  # the last line of a stream needs no newline
        peer.close()
        assert connection.receive_all() == [{"method": "e"}]
        assert connection.receive_all() == []
    finally:
        peer.close()
        connection.close()
