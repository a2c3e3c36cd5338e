"""Waiting until what a process sent over TCP has been read by its peers (Linux).

Closing a Zenoh session drops what its peers have not read yet: the bytes still in
the TCP queues between the two processes (measured, zenoh 1.10.2: a replay to a slow
subscriber lost 60 % of its messages at close, though the process stayed alive after
it). Zenoh tells nothing of it, but Linux does: ``/proc/net/tcp`` holds, per socket,
the bytes sent and not yet acknowledged (``tx_queue``) and the bytes received and not
yet read by the process (``rx_queue``). ``in_flight`` adds, for this process's
established TCP sockets, their ``tx_queue`` and, where the peer socket is on this host
(loopback), its ``rx_queue``. For a peer on another host only the first part is seen.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

ESTABLISHED = "01"
TABLES = ("/proc/net/tcp", "/proc/net/tcp6")


@dataclass(frozen=True)
class Row:
    local: str
    remote: str
    state: str
    tx: int
    rx: int
    inode: int


def parse_table(text: str) -> list[Row]:
    """The rows of a ``/proc/net/tcp`` table (the header line skipped, odd lines too)."""
    rows = []
    for line in text.splitlines()[1:]:
        fields = line.split()
        if len(fields) < 10 or ":" not in fields[4]:
            continue
        tx, _, rx = fields[4].partition(":")
        try:
            rows.append(
                Row(fields[1], fields[2], fields[3], int(tx, 16), int(rx, 16), int(fields[9]))
            )
        except ValueError:
            continue
    return rows


def pending(rows: Iterable[Row], ours: set[int]) -> int:
    """Bytes not yet read by the peers of the established sockets whose inode is in ``ours``."""
    rows = list(rows)
    by_ends = {(r.local, r.remote): r for r in rows}
    total = 0
    for r in rows:
        if r.inode in ours and r.state == ESTABLISHED:
            total += r.tx
            peer = by_ends.get((r.remote, r.local))
            if peer is not None and peer.inode not in ours:
                total += peer.rx
    return total


def socket_inodes(pid: int | str = "self") -> set[int]:
    """The inodes of the sockets a process holds open (its ``/proc/<pid>/fd`` links)."""
    found = set()
    fd_dir = Path(f"/proc/{pid}/fd")
    for fd in fd_dir.iterdir():
        try:
            target = os.readlink(fd)
        except OSError:  # closed meanwhile
            continue
        if target.startswith("socket:["):
            found.add(int(target[8:-1]))
    return found


def in_flight() -> int | None:
    """Bytes this process sent over TCP that its peers have not read; None where Linux's
    tables cannot be read (another system): the caller then waits a fixed time."""
    try:
        ours = socket_inodes()
        rows = []
        for table in TABLES:
            if os.path.exists(table):
                rows += parse_table(Path(table).read_text())
    except OSError:
        return None
    if not rows and not os.path.exists(TABLES[0]):
        return None
    return pending(rows, ours)
