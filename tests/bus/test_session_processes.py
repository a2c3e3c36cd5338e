"""Zenoh sessions on loopback: configuration, pub/sub, liveliness, star routing."""

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from bus import keys
from bus.errors import BusError
from bus.session import (
    HUB_RUNTIME,
    SPOKE_RUNTIME,
    TCP_BUFFER_BYTES,
    BusConfig,
    SessionError,
    config_entries,
    free_tcp_port,
    hub_config,
    local_connect_endpoint,
    open_session,
    spoke_config,
    zenoh_config,
)

pytestmark = pytest.mark.processes  # Zenoh sessions on loopback, and interpreters

RUN = "test-session"
ROOT = str(Path(__file__).resolve().parents[2])


def poll(fn, timeout=3.0, interval=0.002):
    """Call fn until it returns something other than None, or the timeout passes."""
    deadline = time.monotonic() + timeout
    while True:
        value = fn()
        if value is not None or time.monotonic() > deadline:
            return value
        time.sleep(interval)


def put_until_received(publisher_session, key, subscriber, payload=b"hello", timeout=3.0):
    """Put repeatedly (the subscription propagates asynchronously) until one arrives."""

    def attempt():
        publisher_session.put(key, payload)
        time.sleep(0.005)
        return subscriber.try_recv()

    return poll(attempt, timeout=timeout)


def get_json(conf, key):
    return json.loads(conf.get_json(key))


def test_hub_and_spoke_configs():
    hub = hub_config(7447)
    assert hub.mode == "peer"
    assert hub.listen == ("tcp/127.0.0.1:7447",)
    assert hub.connect == ()
    spoke = spoke_config(7447, host="10.0.0.2")
    assert spoke.listen == ()
    assert spoke.connect == ("tcp/10.0.0.2:7447",)
    assert spoke.gossip is False
    assert spoke_config(7447, host="::1").connect == ("tcp/[::1]:7447",)
    assert spoke_config(7447, mode="client").mode == "client"


def test_zenoh_config_applies_our_settings():
    conf = zenoh_config(spoke_config(7447))
    assert get_json(conf, "mode") == "peer"
    assert get_json(conf, "listen/endpoints") == []
    assert get_json(conf, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    assert get_json(conf, "scouting/multicast/enabled") is False
    assert get_json(conf, "scouting/gossip/enabled") is False
    conf = zenoh_config(BusConfig(multicast_scouting=True, gossip=True))
    assert get_json(conf, "scouting/multicast/enabled") is True
    assert get_json(conf, "scouting/gossip/enabled") is True


def test_config_file_is_the_base_and_given_fields_win(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text(
        "{ // a JSON5 file\n"
        '  mode: "client",\n'
        '  connect: { endpoints: ["tcp/127.0.0.1:9000"] },\n'
        "  scouting: { multicast: { enabled: true } },\n"
        "  transport: { link: { tx: { lease: 3000 } } },\n"
        "}\n"
    )
    conf = zenoh_config(BusConfig(config_file=str(path)))
    assert get_json(conf, "mode") == "client"
    assert get_json(conf, "connect/endpoints") == ["tcp/127.0.0.1:9000"]
    assert get_json(conf, "transport/link/tx/lease") == 3000
    assert get_json(conf, "scouting/multicast/enabled") is False  # always ours
    conf = zenoh_config(BusConfig(config_file=str(path), connect=("tcp/127.0.0.1:9001",)))
    assert get_json(conf, "connect/endpoints") == ["tcp/127.0.0.1:9001"]
    assert get_json(conf, "mode") == "client"
    assert ("mode", '"peer"') not in config_entries(BusConfig(config_file=str(path)))


def test_unreadable_config_file_raises_session_error(tmp_path):
    with pytest.raises(SessionError, match="config_file"):
        zenoh_config(BusConfig(config_file=str(tmp_path / "missing.json5")))
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(BusError, match="config_file"):
        zenoh_config(BusConfig(config_file=str(bad)))


def test_put_on_hub_arrives_at_spoke_and_back():
    port = free_tcp_port()
    with open_session(hub_config(port)) as hub, open_session(spoke_config(port)) as spoke:
        down = spoke.declare_subscriber(keys.sensor(RUN, 0))
        up = hub.declare_subscriber(keys.cmd(RUN, 0))
        sample = put_until_received(hub, keys.sensor(RUN, 0), down, b"reading")
        assert sample is not None, "sensor put on the hub never reached the spoke"
        assert sample.payload.to_bytes() == b"reading"
        assert str(sample.key_expr) == keys.sensor(RUN, 0)
        sample = put_until_received(spoke, keys.cmd(RUN, 0), up, b"command")
        assert sample is not None, "cmd put on the spoke never reached the hub"
        assert keys.parse(sample.key_expr) == keys.KeyInfo(RUN, "cmd", 0)


def test_callback_subscriber_inside_with_does_not_hang():
    port = free_tcp_port()
    got = []
    with open_session(hub_config(port)) as hub, open_session(spoke_config(port)) as spoke:
        spoke.declare_subscriber(keys.world_run(RUN), lambda s: got.append(s.payload.to_bytes()))

        def attempt():
            hub.put(keys.world_run(RUN), b"cfg")
            time.sleep(0.005)
            return got[0] if got else None

        assert poll(attempt) == b"cfg"


def test_liveliness_token_seen_and_its_end_seen():
    port = free_tcp_port()
    with open_session(hub_config(port)) as hub:
        watch = hub.liveliness().declare_subscriber(keys.agent_tokens(RUN), history=True)
        with open_session(spoke_config(port)) as agent:
            # held on purpose: a token that is not referenced is undeclared at once
            _token = agent.liveliness().declare_token(keys.agent_token(RUN, 2))
            sample = poll(watch.try_recv)
            assert sample is not None, "token never seen"
            assert sample.kind == zenoh.SampleKind.PUT
            assert keys.parse(sample.key_expr) == keys.KeyInfo(RUN, "agent_token", 2)
            replies = hub.liveliness().get(keys.agent_tokens(RUN), timeout=2.0)
            alive = {str(r.ok.key_expr) for r in replies if r.ok is not None}
            assert alive == {keys.agent_token(RUN, 2)}
        sample = poll(watch.try_recv)
        assert sample is not None, "end of token never seen after the session closed"
        assert sample.kind == zenoh.SampleKind.DELETE
        assert str(sample.key_expr) == keys.agent_token(RUN, 2)
        replies = hub.liveliness().get(keys.agent_tokens(RUN), timeout=2.0)
        assert [r for r in replies if r.ok is not None] == []


def test_world_token_seen_by_spoke_and_undeclared():
    port = free_tcp_port()
    with open_session(hub_config(port)) as world, open_session(spoke_config(port)) as agent:
        token = world.liveliness().declare_token(keys.world_token(RUN))

        def query(want_empty=False):
            replies = agent.liveliness().get(keys.world_token(RUN), timeout=1.0)
            found = sorted({str(r.ok.key_expr) for r in replies if r.ok is not None})
            if want_empty:
                return found if not found else None
            return found or None

        assert poll(query) == [keys.world_token(RUN)]
        token.undeclare()
        assert poll(lambda: query(want_empty=True)) == []


def test_unreferenced_token_is_undeclared_at_once():
    """A zenoh-python fact callers must know: keep the LivelinessToken referenced."""
    port = free_tcp_port()
    with open_session(hub_config(port)) as world, open_session(spoke_config(port)) as agent:
        agent.liveliness().declare_token(keys.agent_token(RUN, 7))  # dropped at once
        held = agent.liveliness().declare_token(keys.agent_token(RUN, 8))

        def alive():
            replies = world.liveliness().get(keys.agent_tokens(RUN), timeout=1.0)
            found = {str(r.ok.key_expr) for r in replies if r.ok is not None}
            return found if keys.agent_token(RUN, 8) in found else None

        assert poll(alive) == {keys.agent_token(RUN, 8)}
        held.undeclare()


def test_star_routing_peer_spokes_do_not_hear_each_other_client_spoke_does():
    """Documents a measured zenoh 1.10 fact the recorder depends on (see spoke_config)."""
    port = free_tcp_port()
    key = keys.telemetry(RUN, 1)
    with (
        open_session(hub_config(port)) as _world,
        open_session(spoke_config(port)) as agent,
        open_session(spoke_config(port)) as other_agent,
        open_session(spoke_config(port, mode="client")) as recorder,
    ):
        peer_sub = other_agent.declare_subscriber(key)
        recorder_sub = recorder.declare_subscriber(key)
        time.sleep(0.05)
        sample = put_until_received(agent, key, recorder_sub, b"telemetry")
        assert sample is not None, "a client spoke must hear a peer spoke through the hub"
        time.sleep(0.05)
        assert peer_sub.try_recv() is None, "zenoh now routes peer spoke to peer spoke"


def test_client_with_nobody_listening_raises():
    port = free_tcp_port()
    with pytest.raises(SessionError, match="cannot open"):
        open_session(spoke_config(port, mode="client"))


def test_free_tcp_port_is_bindable():
    port = free_tcp_port()
    assert 0 < port < 65536
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", port))


def test_runtimes_are_constants_not_set_at_import():
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [ROOT, env.get("PYTHONPATH")]))
    code = "import os, bus.session; print(os.environ.get('ZENOH_RUNTIME'))"
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=30
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == ["None"]
    assert SPOKE_RUNTIME.endswith("tx:(handover:app))")
    assert HUB_RUNTIME.endswith("tx:(worker_threads:1))")


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"mode": "router"}, "mode"),
        ({"mode": ""}, "mode"),
        ({"listen": "tcp/127.0.0.1:7447"}, "listen"),
        ({"listen": ("127.0.0.1:7447",)}, "listen"),
        ({"listen": ("tcp/127.0.0.1",)}, "listen"),
        ({"listen": ("tcp/127.0.0.1:70000",)}, "listen"),
        ({"listen": ("http/127.0.0.1:80",)}, "listen"),
        ({"listen": (7447,)}, "listen"),
        ({"connect": ("tcp/127.0.0.1:0",)}, "connect"),
        ({"connect": ("tcp/:7447",)}, "connect"),
        ({"connect": ("tcp/host name:7447",)}, "connect"),
        ({"connect": None}, "connect"),
        ({"config_file": ""}, "config_file"),
        ({"config_file": 3}, "config_file"),
        ({"multicast_scouting": "no"}, "multicast_scouting"),
        ({"gossip": 1}, "gossip"),
        ({"mode": "client"}, "connect"),
        ({"tcp_buffer": 100}, "tcp_buffer"),
        ({"tcp_buffer": True}, "tcp_buffer"),
        ({"tcp_buffer": 4.0e6}, "tcp_buffer"),
    ],
)
def test_bad_bus_config_names_the_field(kwargs, field):
    with pytest.raises(BusError, match=field):
        BusConfig(**kwargs)
    with pytest.raises(ValueError):
        BusConfig(**kwargs)


def test_good_endpoints_are_accepted():
    cfg = BusConfig(
        listen=["tcp/0.0.0.0:0", "udp/[::1]:7447", "unixsock-stream//tmp/zenoh.sock"],
        connect=("tls/robot-3.local:7447", "quic/10.0.0.1:7447#iface=eth0"),
    )
    assert cfg.listen[0] == "tcp/0.0.0.0:0"
    assert isinstance(cfg.listen, tuple)


@pytest.mark.parametrize(
    ("listen", "connect"),
    [
        ("tcp/0.0.0.0:7447", "tcp/127.0.0.1:7447"),
        ("tcp/[::]:7447", "tcp/[::1]:7447"),
        ("tls/0.0.0.0:7447?prio=1", "tls/127.0.0.1:7447?prio=1"),
        ("tcp/[::]:7447#iface=a:b", "tcp/[::1]:7447#iface=a:b"),
        ("tcp/192.168.1.5:7447", "tcp/192.168.1.5:7447"),
        ("tcp/[::1]:7447", "tcp/[::1]:7447"),
        ("unixsock-stream//tmp/zenoh.sock", "unixsock-stream//tmp/zenoh.sock"),
    ],
)
def test_a_wildcard_listener_is_reached_on_loopback(listen, connect):
    assert local_connect_endpoint(listen) == connect


@pytest.mark.parametrize(
    ("port", "helper"), [(-1, hub_config), (0, spoke_config), (True, hub_config)]
)
def test_bad_ports(port, helper):
    with pytest.raises(BusError, match="port"):
        helper(port)


def _receive_buffers(port):
    """skmem rb (the receive buffer, bytes) of each established TCP socket on ``port``."""
    out = subprocess.run(
        ["ss", "-tmnH", "state", "established", f"( sport = :{port} or dport = :{port} )"],
        capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    return [int(part.split(",rb")[1].split(",")[0]) for part in out.split("skmem:(")[1:]]


@pytest.mark.skipif(shutil.which("ss") is None, reason="needs ss (iproute2)")
def test_tcp_links_get_the_configured_buffers():
    """Both ends of a hub-spoke link: the kernel reports twice what was set (its
    bookkeeping), capped by net.core.rmem_max; autotuning starts far lower."""
    port = free_tcp_port()
    with open_session(hub_config(port)), open_session(spoke_config(port, mode="client")):
        buffers = poll(lambda: b if len(b := _receive_buffers(port)) == 2 else None) or []
    cap = int(Path("/proc/sys/net/core/rmem_max").read_text())
    assert len(buffers) == 2
    assert all(rb == 2 * min(TCP_BUFFER_BYTES, cap) for rb in buffers), buffers


def test_tcp_buffers_are_left_to_a_config_file_or_to_none(tmp_path):
    path = tmp_path / "z.json5"
    path.write_text("{}")
    assert ("transport/link/tcp/so_rcvbuf", str(TCP_BUFFER_BYTES)) in config_entries(BusConfig())
    assert not any("so_rcvbuf" in key for key, _ in config_entries(BusConfig(tcp_buffer=None)))
    on_file = config_entries(BusConfig(config_file=str(path)))
    assert not any("so_rcvbuf" in key for key, _ in on_file)
