"""Key expressions of docs/protocol.md."""

import pytest

from bus import keys
from bus.errors import BusError
from bus.keys import KeyInfo


def test_keys_match_the_spec_table():
    assert keys.sensor("r1", 3) == "swarm/r1/agent/3/sensor"
    assert keys.cmd("r1", 0) == "swarm/r1/agent/0/cmd"
    assert keys.telemetry("r1", 12) == "swarm/r1/agent/12/telemetry"
    assert keys.world_state("r1") == "swarm/r1/world/state"
    assert keys.world_run("r1") == "swarm/r1/world/run"
    assert keys.event("r1") == "swarm/r1/event"
    assert keys.everything("r1") == "swarm/r1/**"
    assert keys.agent_token("r1", 4) == "swarm/r1/alive/agent/4"
    assert keys.world_token("r1") == "swarm/r1/alive/world"
    assert keys.agent_tokens("r1") == "swarm/r1/alive/agent/*"
    assert keys.recorder_token("r1") == "swarm/r1/alive/recorder"


def test_every_kind_parses():
    built = {
        kind: keys.KeyInfo("r", kind, 0 if kind in keys.AGENT_KINDS else None).key()
        for kind in keys.KINDS
    }
    assert {kind: keys.parse(key).kind for kind, key in built.items()} == {k: k for k in built}


@pytest.mark.parametrize("run", ["-x", ".", "..", "_a", "a" * 65, "run\n", "a b"])
def test_run_ids_outside_the_rule_are_refused(run):
    with pytest.raises(keys.KeyExprError):
        keys.check_run(run)
    with pytest.raises(keys.KeyExprError):
        keys.parse(f"swarm/{run}/event")


@pytest.mark.parametrize(
    ("key", "info"),
    [
        ("swarm/run-1/agent/3/sensor", KeyInfo("run-1", "sensor", 3)),
        ("swarm/run-1/agent/0/cmd", KeyInfo("run-1", "cmd", 0)),
        ("swarm/a.b_c/agent/17/telemetry", KeyInfo("a.b_c", "telemetry", 17)),
        ("swarm/R/world/state", KeyInfo("R", "state")),
        ("swarm/R/world/run", KeyInfo("R", "run")),
        ("swarm/R/event", KeyInfo("R", "event")),
        ("swarm/R/alive/agent/5", KeyInfo("R", "agent_token", 5)),
        ("swarm/R/alive/world", KeyInfo("R", "world_token")),
        ("swarm/R/alive/recorder", KeyInfo("R", "recorder_token")),
    ],
)
def test_parse_and_back(key, info):
    assert keys.parse(key) == info
    assert info.key() == key


@pytest.mark.parametrize(
    "key",
    [
        "",
        "swarm",
        "swarm/r",
        "swarm/r/**",
        "swarm/r/agent/*/sensor",
        "swarm/r/agent/03/sensor",
        "swarm/r/agent/-1/sensor",
        "swarm/r/agent/x/cmd",
        "swarm/r/agent/3/other",
        "swarm/r/agent/3/sensor/extra",
        "swarm/r/world/other",
        "swarm/r/alive/agent/*",
        "swarm/r/alive/agent/1/x",
        "swarm/r/event/x",
        "other/r/event",
        "swarm//event",
        "swarm/r$/event",
    ],
)
def test_parse_rejects_keys_outside_the_scheme(key):
    with pytest.raises(BusError, match="not a key"):
        keys.parse(key)


@pytest.mark.parametrize("run", ["", "a/b", "a*", "a$", "a?", "a#", "a b", 7, None])
def test_bad_run_ids(run):
    with pytest.raises(BusError, match="run id"):
        keys.sensor(run, 0)
    with pytest.raises(ValueError, match="run id"):
        keys.everything(run)


@pytest.mark.parametrize("agent", [-1, 1.0, "1", True, None])
def test_bad_agent_indexes(agent):
    with pytest.raises(BusError, match="agent index"):
        keys.cmd("r", agent)
    with pytest.raises(BusError, match="agent index"):
        keys.agent_token("r", agent)


def test_keyinfo_validates_itself():
    with pytest.raises(BusError, match="kind"):
        KeyInfo("r", "bogus")
    with pytest.raises(BusError, match="agent is required"):
        KeyInfo("r", "sensor")
    with pytest.raises(BusError, match="agent must be None"):
        KeyInfo("r", "event", 2)
