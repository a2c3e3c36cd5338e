"""The documented multi-host configurations agree with each other and load in Zenoh; the
router refuses a bad endpoint by name. No processes (test_multihost_processes.py runs them)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh

from bus.session import BusConfig, BusConfigError, zenoh_config
from deploy.multihost.lan import Lan, LanError
from deploy.multihost.router import router_config, router_entries

MULTIHOST = Path(__file__).resolve().parents[2] / "deploy" / "multihost"


def loaded(name: str) -> zenoh.Config:
    return zenoh.Config.from_file(str(MULTIHOST / name))


def get(conf: zenoh.Config, key: str):
    return json.loads(conf.get_json(key))


def port_of(endpoint: str) -> str:
    return endpoint.rsplit(":", 1)[1]


def test_every_host_reaches_the_router_and_the_recorder_the_world():
    router, world, recorder, agent = (
        loaded(f"{n}.json5") for n in ("router", "world-host", "recorder", "agent-host")
    )
    assert get(router, "mode") == "router"
    (router_listen,) = get(router, "listen/endpoints")
    for conf in (world, agent):  # both connect to the router's port, nowhere else
        (endpoint,) = get(conf, "connect/endpoints")
        assert port_of(endpoint) == port_of(router_listen)
    assert get(agent, "connect/endpoints") == get(world, "connect/endpoints")
    assert get(agent, "mode") == "client" and get(agent, "listen/endpoints") == []
    assert get(recorder, "mode") == "client"  # it must hear the agents (bus/session.py)
    assert get(recorder, "connect/endpoints") == get(world, "listen/endpoints")
    for conf in (router, world, recorder, agent):
        assert get(conf, "scouting/multicast/enabled") is False


@pytest.mark.parametrize("name", ["world-host", "recorder", "agent-host"])
def test_a_node_opens_its_documented_file_as_its_zenoh_config(name):
    cfg = BusConfig(mode="client" if name != "world-host" else "peer",
                    config_file=str(MULTIHOST / f"{name}.json5"))  # fmt: skip
    conf = zenoh_config(cfg)
    assert get(conf, "connect/endpoints") == get(loaded(f"{name}.json5"), "connect/endpoints")


def test_router_config_over_defaults_and_over_a_file():
    assert ("mode", '"router"') in router_entries((), on_file=False)
    conf = router_config(("tcp/127.0.0.1:0",))
    assert get(conf, "mode") == "router"
    assert get(conf, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    conf = router_config((), str(MULTIHOST / "router.json5"))
    assert get(conf, "listen/endpoints") == ["tcp/0.0.0.0:7447"]


def test_router_refuses_a_bad_endpoint_by_name():
    with pytest.raises(BusConfigError, match="tcp/nowhere"):
        router_config(("tcp/nowhere",))


@pytest.mark.parametrize(
    ("hosts", "problem"),
    [
        ({}, "at least one host"),
        ({"World": "10.77.0.1"}, "host name"),
        ({"w": "10.77.0.300"}, "not an IPv4 address"),
        ({"a": "10.77.0.1", "b": "10.77.0.1"}, "share an address"),
        ({"a": "10.77.0.1", "b": "10.78.0.1"}, "not in one /24"),
    ],
)
def test_a_lan_of_bad_hosts_is_refused_before_any_namespace_is_made(hosts, problem):
    with pytest.raises(LanError, match=problem):
        Lan(hosts)
