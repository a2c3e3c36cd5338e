"""Opening Zenoh sessions from a small typed configuration.

The pure part (``BusConfig``, ``config_entries``) decides which Zenoh settings to
apply; the thin shell (``zenoh_config``, ``open_session``) applies them.
A star topology is what scales (docs/architecture.md#topology): the world
is the hub (``hub_config``), agents and the recorder are spokes (``spoke_config``).
"""

from __future__ import annotations

import hashlib
import json
import re
import socket
from collections.abc import Sequence
from dataclasses import dataclass

import zenoh

from bus.errors import BusError
from bus.messages import MAX_MESSAGE_BYTES  # also the most one message into the hub may be

#: ``ZENOH_RUNTIME`` values that launchers may put into a child's environment (nothing
#: here sets them; they must be in the environment before zenoh starts its runtime).
#: Both hand rx over to the app runtime, on one worker thread. A spoke (agent, recorder)
#: hands tx over too, every Zenoh task on one thread: an agent's telemetry and command
#: then leave in one write once its callback returns. Its callbacks must then never
#: block on a full tx queue (an agent puts two small messages a reading). The hub keeps
#: a tx thread: its rx blocks when a slow recorder's queue is full, and with tx on the
#: same thread nothing would drain it (the swarm froze and Zenoh closed the links). It has
#: two app threads: with one, a client that stops reading its link (docs/architecture.md,
#: Isolation) held every step until its lease expired, 10 s (measured, zenoh 1.10.2).
SPOKE_RUNTIME = (
    "(rx:(handover:app),net:(handover:app),acc:(handover:app),"
    "app:(worker_threads:1),tx:(handover:app))"
)
HUB_RUNTIME = (
    "(rx:(handover:app),net:(handover:app),acc:(handover:app),"
    "app:(worker_threads:2),tx:(worker_threads:1))"
)

MODES = ("peer", "client")
TCP_BUFFER_BYTES = 4 << 20  # the kernel caps it at net.core.rmem_max / wmem_max
IP_PROTOCOLS = frozenset({"tcp", "udp", "tls", "quic", "ws"})
PATH_PROTOCOLS = frozenset({"unixsock-stream", "unixpipe", "serial"})

_HOST_PORT_RE = re.compile(r"(?P<host>\[[0-9A-Fa-f:.%a-zA-Z]+\]|[A-Za-z0-9_.-]+):(?P<port>[0-9]+)")


_ZID_RE = re.compile(r"[0-9a-f]{1,32}")
#: every message kind Zenoh's access control knows
ACL_MESSAGES = (
    "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
    "liveliness_token", "liveliness_query", "declare_liveliness_subscriber",
)  # fmt: skip
#: what a client that is none of the run's nodes may not send into the hub on the run's keys
#: (it may subscribe, query and watch liveliness there, and use any other key)
RUN_ONLY_MESSAGES = ("put", "delete", "reply", "declare_queryable", "liveliness_token")
LINK_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "serial", "unixsock-stream", "unixpipe")


class BusConfigError(BusError, ValueError):
    """A BusConfig field with a bad value."""


class SessionError(BusError):
    """Zenoh refused the configuration or could not open the session; ``reason`` is
    Zenoh's own word for it, in one line."""

    def __init__(self, message: str, reason: str = "") -> None:
        super().__init__(message)
        self.reason = reason or message


def check_endpoint(endpoint: str, *, listening: bool = False) -> str:
    """Return ``endpoint`` if it looks like ``proto/host:port`` (or ``proto/path``).

    Port 0 (any free port) is accepted only for a listening endpoint.
    Zenoh's ``?metadata`` and ``#config`` suffixes are allowed.
    """
    if not isinstance(endpoint, str):
        raise BusConfigError(f"endpoint must be a string, got {endpoint!r}")
    proto, sep, rest = endpoint.partition("/")
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if not sep or not address:
        raise BusConfigError(f"endpoint must look like 'proto/host:port', got {endpoint!r}")
    if proto in PATH_PROTOCOLS:
        return endpoint
    if proto not in IP_PROTOCOLS:
        known = sorted(IP_PROTOCOLS | PATH_PROTOCOLS)
        raise BusConfigError(f"endpoint protocol must be one of {known}, got {endpoint!r}")
    match = _HOST_PORT_RE.fullmatch(address)
    if match is None:
        raise BusConfigError(f"endpoint must look like '{proto}/host:port', got {endpoint!r}")
    port = int(match["port"])
    if not (0 if listening else 1) <= port <= 65535:
        raise BusConfigError(f"endpoint port out of range in {endpoint!r}")
    return endpoint


_WILDCARD_HOSTS = {"0.0.0.0": "127.0.0.1", "[::]": "[::1]"}


def local_connect_endpoint(listen: str) -> str:
    """Where a process on the same host connects to reach ``listen``: a wildcard host
    (``0.0.0.0``, ``[::]``), which means every interface to a listener, becomes loopback."""
    proto, _, rest = check_endpoint(listen, listening=True).partition("/")
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    host, sep, port = address.rpartition(":")
    if sep and host in _WILDCARD_HOSTS:
        return f"{proto}/{_WILDCARD_HOSTS[host]}:{port}{rest[len(address) :]}"
    return listen


def _endpoints(field: str, value: object, *, listening: bool) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, Sequence):
        raise BusConfigError(f"{field} must be a sequence of endpoint strings, got {value!r}")
    out = []
    for item in value:
        try:
            out.append(check_endpoint(item, listening=listening))
        except BusConfigError as exc:
            raise BusConfigError(f"{field}: {exc}") from None
    return tuple(out)


#: the one client the hub admits like a node besides the run's own (docs/architecture.md,
#: Isolation): a tool or a test that must put on the run's keys opens its session with
#: ``zid=node_zid(run, GUEST)``; what it sends is checked and counted as a node's is
GUEST = "guest"


def node_zid(run: str, node: str) -> str:
    """The Zenoh id of the run's node ``node`` ("world", "recorder", "agent-3"): a function
    of the run id and the node's name, so that the hub knows its nodes from every other
    client of the bus (docs/architecture.md, Isolation). Zenoh admits one session per id:
    a second process claiming a node's name is refused while the first is connected."""
    digest = hashlib.blake2b(f"cp-node/v1/{run}/{node}".encode(), digest_size=15).hexdigest()
    return "c9" + digest


@dataclass(frozen=True)
class Guard:
    """What the hub does for its nodes against every other client (docs/architecture.md,
    Isolation): messages to an outsider are dropped when its link is full (the nodes'
    are never); an outsider may subscribe and query anywhere, but on the ``protected``
    keys (the run's) put only on ``open_puts`` (the real rovers' poses), and declare no
    token or queryable there; no message in is larger than ``max_message`` bytes."""

    nodes: tuple[str, ...]  # the Zenoh ids of the run's nodes (node_zid)
    protected: tuple[str, ...] = ("swarm/**",)  # where outsiders may not put (the run's keys)
    open_puts: tuple[str, ...] = ()  # key expressions in there that any client may put on
    max_message: int = MAX_MESSAGE_BYTES
    admission: bool = True  # False: keep the access control of the Zenoh config file

    def __post_init__(self) -> None:
        for field in ("nodes", "protected", "open_puts"):
            value = getattr(self, field)
            if isinstance(value, str) or not isinstance(value, Sequence):
                raise BusConfigError(f"{field} must be a sequence of strings, got {value!r}")
            object.__setattr__(self, field, tuple(value))
        if not self.nodes or not all(
            isinstance(z, str) and _ZID_RE.fullmatch(z) for z in self.nodes
        ):
            raise BusConfigError(f"nodes must be Zenoh ids (hex), got {self.nodes!r}")
        for field in ("protected", "open_puts"):
            if not all(isinstance(k, str) and k for k in getattr(self, field)):
                raise BusConfigError(
                    f"{field} must be key expressions, got {getattr(self, field)!r}"
                )
        if not self.protected:
            raise BusConfigError("protected must name at least one key expression, got ()")
        if (
            isinstance(self.max_message, bool)
            or not isinstance(self.max_message, int)
            or not (1 << 16 <= self.max_message <= 1 << 30)
        ):
            raise BusConfigError(
                f"max_message must be bytes in [2**16, 2**30], got {self.max_message!r}"
            )

    def entries(self) -> list[tuple[str, str]]:
        """The Zenoh settings: QoS overwrites on egress (every client: drop when full; the
        nodes: block, applied after), access control, the largest message."""
        nodes = list(self.nodes)
        publications = ["put", "delete"]
        qos = [
            {"id": "outsiders-drop", "messages": publications, "flows": ["egress"],
             "overwrite": {"congestion_control": "drop"}},
            {"id": "nodes-block", "zids": nodes, "messages": publications, "flows": ["egress"],
             "overwrite": {"congestion_control": "block"}},
        ]  # fmt: skip
        every = list(ACL_MESSAGES)
        rules = [
            {"id": "nodes", "messages": every, "flows": ["ingress", "egress"],
             "permission": "allow", "key_exprs": ["**"]},
            {"id": "to-anyone", "messages": every, "flows": ["egress"],
             "permission": "allow", "key_exprs": ["**"]},
            {"id": "from-anyone", "messages": every, "flows": ["ingress"],
             "permission": "allow", "key_exprs": ["**"]},
            {"id": "not-into-the-run", "messages": list(RUN_ONLY_MESSAGES),
             "flows": ["ingress"], "permission": "deny", "key_exprs": list(self.protected)},
        ]  # fmt: skip
        subjects = [{"id": "nodes", "zids": nodes}, {"id": "anyone"}]
        policies = [
            {"rules": ["nodes"], "subjects": ["nodes"]},
            {"rules": ["to-anyone", "from-anyone", "not-into-the-run"], "subjects": ["anyone"]},
        ]
        if self.open_puts:
            # a deny wins within a subject, an allow across them: the open keys are allowed
            # to a second catch-all subject (told apart from the first by its protocols)
            rules.append({"id": "open-puts", "messages": ["put"], "flows": ["ingress"],
                          "permission": "allow", "key_exprs": list(self.open_puts)})  # fmt: skip
            subjects.append({"id": "anyone-again", "link_protocols": list(LINK_PROTOCOLS)})
            policies.append({"rules": ["open-puts"], "subjects": ["anyone-again"]})
        acl = {
            "enabled": True,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        }
        return [
            ("qos/network", json.dumps(qos)),
            *([("access_control", json.dumps(acl))] if self.admission else []),
            ("transport/link/rx/max_message_size", json.dumps(self.max_message)),
        ]


@dataclass(frozen=True)
class BusConfig:
    """How to open a Zenoh session.

    Without ``config_file`` every field is applied to Zenoh's defaults (so an empty
    ``listen`` means: listen nowhere). With ``config_file`` the file is loaded first
    and only fields that differ from their defaults are applied on top of it, except
    the two scouting switches, which are always applied (multicast scouting stays
    off unless asked for here).
    """

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: str | None = None
    multicast_scouting: bool = False
    gossip: bool = False
    # SO_RCVBUF and SO_SNDBUF of TCP links, bytes (None: the kernel's autotuning). With
    # autotuning the recorder's link, busy in bursts, hit zero TCP windows, each of which
    # stalled the whole swarm.
    tcp_buffer: int | None = TCP_BUFFER_BYTES
    zid: str | None = None  # the session's Zenoh id (node_zid); None: a random one
    guard: Guard | None = None  # a hub's protection of its nodes (Guard)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise BusConfigError(f"mode must be one of {list(MODES)}, got {self.mode!r}")
        object.__setattr__(self, "listen", _endpoints("listen", self.listen, listening=True))
        object.__setattr__(self, "connect", _endpoints("connect", self.connect, listening=False))
        if self.config_file is not None and (
            not isinstance(self.config_file, str) or not self.config_file
        ):
            raise BusConfigError(
                f"config_file must be a non-empty path or None, got {self.config_file!r}"
            )
        for field in ("multicast_scouting", "gossip"):
            value = getattr(self, field)
            if not isinstance(value, bool):
                raise BusConfigError(f"{field} must be a bool, got {value!r}")
        if self.tcp_buffer is not None and (
            isinstance(self.tcp_buffer, bool)
            or not isinstance(self.tcp_buffer, int)
            or not 4096 <= self.tcp_buffer <= 1 << 30
        ):
            raise BusConfigError(
                f"tcp_buffer must be None or bytes in [4096, 2**30], got {self.tcp_buffer!r}"
            )
        if self.zid is not None and not (
            isinstance(self.zid, str) and _ZID_RE.fullmatch(self.zid) and self.zid.strip("0")
        ):
            raise BusConfigError(f"zid must be 1 to 32 lowercase hex digits, got {self.zid!r}")
        if self.guard is not None and not isinstance(self.guard, Guard):
            raise BusConfigError(f"guard must be a Guard or None, got {self.guard!r}")
        if (
            self.mode == "client"
            and not self.connect
            and self.config_file is None
            and not self.multicast_scouting
        ):
            raise BusConfigError(
                "connect must name an endpoint in client mode (no config_file, no scouting), got ()"
            )


_DEFAULT = BusConfig()


def config_entries(cfg: BusConfig) -> list[tuple[str, str]]:
    """The (key, JSON5 value) pairs to insert into the Zenoh config, in order."""
    on_file = cfg.config_file is not None
    entries = [
        ("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting)),
        ("scouting/gossip/enabled", json.dumps(cfg.gossip)),
    ]
    if not on_file or cfg.mode != _DEFAULT.mode:
        entries.append(("mode", json.dumps(cfg.mode)))
    if cfg.tcp_buffer is not None and (not on_file or cfg.tcp_buffer != _DEFAULT.tcp_buffer):
        for option in ("so_rcvbuf", "so_sndbuf"):
            entries.append((f"transport/link/tcp/{option}", json.dumps(cfg.tcp_buffer)))
    if not on_file or cfg.listen:
        entries.append(("listen/endpoints", json.dumps(list(cfg.listen))))
    if not on_file or cfg.connect:
        entries.append(("connect/endpoints", json.dumps(list(cfg.connect))))
    if cfg.zid is not None:
        entries.append(("id", json.dumps(cfg.zid)))
    if cfg.guard is not None:
        entries.extend(cfg.guard.entries())
    return entries


def zenoh_config(cfg: BusConfig) -> zenoh.Config:
    """Build the ``zenoh.Config`` for ``cfg``; raise SessionError if Zenoh refuses it."""
    try:
        conf = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
    except zenoh.ZError as exc:
        raise SessionError(f"config_file {cfg.config_file!r} cannot be loaded: {exc}") from exc
    for key, value in config_entries(cfg):
        try:
            conf.insert_json5(key, value)
        except zenoh.ZError as exc:
            raise SessionError(f"zenoh refused {key} = {value}: {exc}") from exc
    return conf


def open_session(cfg: BusConfig) -> zenoh.Session:
    """Open a Zenoh session; use it as ``with open_session(cfg) as session:``.

    Always close it (``with`` does): a process that exits with a callback
    subscriber still declared hangs.
    """
    conf = zenoh_config(cfg)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        reason = zenoh_reason(exc)
        raise SessionError(
            f"cannot open a zenoh session ({describe(cfg)}): {reason}", reason
        ) from None


_RUST_SOURCE_RE = re.compile(r"\s*\bat /\S+\.rs:\d+\.?")


def zenoh_reason(exc: BaseException) -> str:
    """A Zenoh error as one line, without the Rust source path it ends with."""
    return " ".join(_RUST_SOURCE_RE.sub("", str(exc)).split())


def describe(cfg: BusConfig) -> str:
    """The session's mode and endpoints, for a message: ``client, connect tcp/h:p``."""
    parts = [cfg.mode]
    if cfg.connect:
        parts.append("connect " + " ".join(cfg.connect))
    if cfg.listen:
        parts.append("listen " + " ".join(cfg.listen))
    if cfg.config_file:
        parts.append(f"config {cfg.config_file}")
    return ", ".join(parts)


def _check_port(port: int, *, listening: bool) -> int:
    low = 0 if listening else 1
    if isinstance(port, bool) or not isinstance(port, int) or not low <= port <= 65535:
        raise BusConfigError(f"port must be an int in [{low}, 65535], got {port!r}")
    return port


def _host(host: str) -> str:
    if not isinstance(host, str) or not host:
        raise BusConfigError(f"host must be a non-empty string, got {host!r}")
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


def hub_config(port: int, host: str = "127.0.0.1") -> BusConfig:
    """The hub of the star (the world): a peer listening on ``tcp/host:port``."""
    return BusConfig(
        mode="peer", listen=(f"tcp/{_host(host)}:{_check_port(port, listening=True)}",)
    )


def spoke_config(port: int, host: str = "127.0.0.1", mode: str = "peer") -> BusConfig:
    """A spoke of the star (agent, recorder): listens nowhere, connects to the hub.

    The hub forwards a peer spoke's messages to clients but not to other peer
    spokes (measured, zenoh 1.10.2, hub in peer or router mode alike). So a spoke
    that must hear other spokes, such as the recorder (agents' telemetry, events,
    liveliness tokens), must use ``mode="client"``; a client raises at open if the
    hub is not listening yet, where a peer opens after about 0.5 s and keeps retrying.
    """
    return BusConfig(
        mode=mode,
        listen=(),
        connect=(f"tcp/{_host(host)}:{_check_port(port, listening=False)}",),
        gossip=False,
    )


def guest_config(port: int, run: str, host: str = "127.0.0.1", mode: str = "client") -> BusConfig:
    """A spoke with the run's GUEST id: the hub admits what it puts as a node's."""
    return BusConfig(
        mode=mode,
        connect=spoke_config(port, host).connect,
        gossip=False,
        zid=node_zid(run, GUEST),
    )


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free on ``host`` a moment ago (another process may take it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]
