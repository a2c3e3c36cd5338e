"""recorder.replay.drain: the bytes a process's TCP peers have not read, from Linux's tables."""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

from recorder.replay.drain import ESTABLISHED, Row, in_flight, parse_table, pending, socket_inodes

TABLE = """\
  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode
   0: 0100007F:1F98 00000000:0000 0A 00000000:00000000 00:00000000 00000000  1000        0 11 1
   1: 0100007F:1F98 0100007F:A000 01 00000100:00000000 00:00000000 00000000  1000        0 12 1
   2: 0100007F:A000 0100007F:1F98 01 00000000:00000020 00:00000000 00000000  1000        0 13 1
   3: 0100007F:1F98 0A000001:B000 01 00000005:00000000 00:00000000 00000000  1000        0 14 1
   garbage line
"""


def test_parse_and_add_what_the_peers_have_not_read():
    rows = parse_table(TABLE)
    assert [r.inode for r in rows] == [11, 12, 13, 14]
    assert rows[1] == Row("0100007F:1F98", "0100007F:A000", ESTABLISHED, 0x100, 0, 12)
    # ours: 12 (its peer 13 is on this host: its unread bytes count) and 14 (remote host)
    assert pending(rows, {11, 12, 14}) == 0x100 + 0x20 + 5
    assert pending(rows, {11}) == 0  # a listening socket has no peer


def test_a_real_socket_pair_unread_then_read():
    with socket.create_server(("127.0.0.1", 0)) as server:
        client = socket.create_connection(server.getsockname())
        peer, _ = server.accept()
        with client, peer:
            mine = os.fstat(client.fileno()).st_ino  # a socket's inode, as /proc names it
            assert mine in socket_inodes()

            def unread() -> int:
                rows = parse_table(Path("/proc/net/tcp").read_text())
                return pending(rows, {mine})

            assert unread() == 0
            client.sendall(b"x" * 1000)
            deadline = time.monotonic() + 5
            while unread() != 1000 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert unread() == 1000  # in the peer's receive queue, not read by it
            assert in_flight() is not None  # (both ends are this process's: it counts 0)
            assert peer.recv(1000, socket.MSG_WAITALL) == b"x" * 1000
            assert unread() == 0
