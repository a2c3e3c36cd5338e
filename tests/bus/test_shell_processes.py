"""The node shell's waits on real Zenoh sessions: the world's run configuration, a
forger's replies skipped, and a stop flag that ends the wait at once. (The direct
callbacks are tested in test_callbacks_processes.py.)"""

import time

import pytest
import zenoh

from agents.runconfig import RunConfig
from bus import keys
from bus.errors import BusError
from bus.messages import pack
from bus.session import free_tcp_port, hub_config, open_session, spoke_config
from bus.shell import fetch_run_config, open_when_ready
from bus.stopflag import StopFlag, Stopped

pytestmark = pytest.mark.processes  # Zenoh sessions on loopback

RUN = "test-shell"
CONFIG = RunConfig(run_id=RUN, n_agents=4, method=2)


def replying(payload: bytes):
    def reply(query: zenoh.Query) -> None:
        query.reply(keys.world_run(RUN), payload)

    return reply


def test_the_world_s_configuration_is_fetched_and_a_forgers_skipped():
    port = free_tcp_port()
    with open_session(hub_config(port)) as hub:
        forged = hub.declare_queryable(keys.world_run(RUN), replying(b"\x81\x91\x01\x01"))
        real = hub.declare_queryable(keys.world_run(RUN), replying(CONFIG.encode()))
        with open_when_ready(spoke_config(port, mode="client"), 10) as spoke:
            assert fetch_run_config(spoke, RUN, 10, StopFlag(), decode=RunConfig.decode) == CONFIG
        forged.undeclare()
        real.undeclare()


def test_only_invalid_replies_end_in_one_error_that_says_so():
    port = free_tcp_port()
    bad = RunConfig(run_id=RUN).to_wire() | {"n_agents": 10**6}

    with open_session(hub_config(port)) as hub:
        forged = hub.declare_queryable(keys.world_run(RUN), replying(pack(bad)))
        with open_when_ready(spoke_config(port, mode="client"), 10) as spoke:
            with pytest.raises(BusError, match="refused .* n_agents") as err:
                fetch_run_config(spoke, RUN, 1.0, StopFlag(), decode=RunConfig.decode)
            assert "\n" not in str(err.value)
        forged.undeclare()


def test_a_set_stop_flag_ends_the_waits_at_once():
    stop = StopFlag()
    stop.set()
    start = time.monotonic()
    with pytest.raises(Stopped):
        open_when_ready(spoke_config(free_tcp_port(), mode="client"), 30, stop)
    port = free_tcp_port()
    with (
        open_session(hub_config(port)) as hub,
        hub.declare_queryable(keys.world_run("other"), replying(b"")),
    ):
        with open_session(spoke_config(port, mode="client")) as spoke:
            with pytest.raises(Stopped) as err:
                fetch_run_config(spoke, RUN, 30, stop, decode=RunConfig.decode)
    assert time.monotonic() - start < 5.0
    assert err.value.exit_status == 130
