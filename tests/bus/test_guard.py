"""The nodes' ids and the hub's Guard (bus.session): what they put into the Zenoh config,
and that Zenoh takes it."""

import json

import pytest

from bus.session import (
    GUEST,
    BusConfig,
    BusConfigError,
    Guard,
    config_entries,
    guest_config,
    node_zid,
    zenoh_config,
)


def test_node_ids_are_a_function_of_run_and_name():
    assert node_zid("t", "agent-1") == node_zid("t", "agent-1")
    ids = {node_zid(run, name) for run in ("t", "u") for name in ("world", "agent-1", GUEST)}
    assert len(ids) == 6 and all(len(z) == 32 and z.startswith("c9") for z in ids)
    assert guest_config(7447, "t").zid == node_zid("t", GUEST)


def test_the_guard_drops_to_everyone_then_blocks_to_the_nodes_and_admits_poses_only():
    guard = Guard(
        nodes=(node_zid("t", "recorder"),),
        protected=("swarm/t/**",),
        open_puts=("swarm/t/agent/0/pose",),
    )
    cfg = BusConfig(listen=("tcp/127.0.0.1:0",), zid=node_zid("t", "world"), guard=guard)
    entries = dict(config_entries(cfg))
    assert json.loads(entries["id"]) == node_zid("t", "world")
    qos = json.loads(entries["qos/network"])
    assert [rule["overwrite"]["congestion_control"] for rule in qos] == ["drop", "block"]
    assert "zids" not in qos[0] and qos[1]["zids"] == list(guard.nodes)  # order matters
    acl = json.loads(entries["access_control"])
    assert acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    deny = rules["not-into-the-run"]
    assert deny["permission"] == "deny" and deny["key_exprs"] == ["swarm/t/**"]
    assert "put" in deny["messages"] and "liveliness_token" in deny["messages"]
    assert rules["open-puts"]["key_exprs"] == ["swarm/t/agent/0/pose"]
    # the open keys' allow is another subject's: within one subject a deny would win
    assert {p["subjects"][0] for p in acl["policies"] if "open-puts" in p["rules"]} == {
        "anyone-again"
    }
    assert json.loads(entries["transport/link/rx/max_message_size"]) == 1 << 20
    zenoh_config(cfg)  # Zenoh takes every entry
    keep = dict(config_entries(BusConfig(guard=Guard(nodes=guard.nodes, admission=False))))
    assert "access_control" not in keep and "qos/network" in keep


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"nodes": ()}, "nodes"), ({"nodes": ("XYZ",)}, "nodes"),
     ({"nodes": ("c9",), "max_message": 10}, "max_message"),
     ({"nodes": ("c9",), "open_puts": ("",)}, "open_puts"),
     ({"nodes": ("c9",), "protected": ()}, "protected")],
)  # fmt: skip
def test_a_bad_guard_names_its_field(kwargs, field):
    with pytest.raises(BusConfigError, match=field):
        Guard(**kwargs)


def test_a_bad_zid_is_refused():
    for zid in ("", "0000", "C9AB", "x" * 33, 12):
        with pytest.raises(BusConfigError, match="zid"):
            BusConfig(zid=zid)
