"""The agent's reading loop (10.8): readings within a window of steps, counted drops
reported as agent-drops details, and a restarted agent that rejoins at the right phase.
Real Zenoh publishers (a session that listens nowhere delivers to its own subscribers)."""

import json
import threading
import time

import pytest
import zenoh

from agents.node import STEP_WINDOW, AgentLoop
from agents.phase import initial_phase, phase
from agents.plugin import create_controller
from agents.runconfig import RunConfig
from bus import keys
from bus.messages import Command, Sensor, Telemetry
from bus.session import BusConfig, open_session
from bus.shell import reliable_publisher

pytestmark = pytest.mark.processes  # a Zenoh session

RUN = "loop"
PHASE0 = initial_phase(1, 3)


def reading(k: int, heading: float | None = 0.3) -> bytes:
    return Sensor(k, k * 0.05, (1.0, -2.0), (1.1, -2.1), heading, PHASE0).encode()


class Harness:
    """An AgentLoop on real publishers, and what reached the cmd and telemetry keys."""

    def __init__(self, session: zenoh.Session, controller) -> None:
        self.commands: list[Command] = []
        self.telemetry: list[Telemetry] = []
        self.reports: list[dict[str, int]] = []
        self._lock = threading.Lock()
        self._subs = [
            session.declare_subscriber(keys.cmd(RUN, 0), self._on(self.commands, Command)),
            session.declare_subscriber(keys.telemetry(RUN, 0), self._on(self.telemetry, Telemetry)),
        ]
        self.loop = AgentLoop(
            controller,
            reliable_publisher(session, keys.cmd(RUN, 0)),
            reliable_publisher(session, keys.telemetry(RUN, 0)),
            lambda detail: self.reports.append(json.loads(detail)),
        )

    def _on(self, into: list, cls):
        def callback(sample: zenoh.Sample) -> None:
            with self._lock:
                into.append(cls.decode(sample.payload.to_bytes()))

        return callback

    def feed(self, *steps: int) -> None:
        for k in steps:
            self.loop.on_payload(reading(k))

    def answered_steps(self, count: int) -> list[int]:
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            with self._lock:
                if len(self.commands) >= count:
                    return [c.k for c in self.commands]
            time.sleep(0.01)
        pytest.fail(f"{len(self.commands)} commands arrived, expected {count}")


@pytest.fixture
def session():
    with open_session(BusConfig()) as s:
        yield s


def method1():
    return create_controller(RunConfig(run_id=RUN, n_agents=3, method=1), 1)


def test_a_reading_far_ahead_does_not_make_the_real_ones_stale(session):
    h = Harness(session, method1())
    h.feed(0, 1, 2, 10**12, 3, 4, 2**63, 5)
    assert h.answered_steps(6) == [0, 1, 2, 3, 4, 5]
    assert h.loop.last_k == 5
    assert h.loop.drops.as_dict() == {"future-step": 2}
    assert h.reports == [{"future-step": 1}]  # at most one event a second while drops come
    h.loop.final_report()
    assert h.reports == [{"future-step": 1}, {"future-step": 1}]  # summed: the totals


def test_the_window_edge_and_a_real_jump_beyond_it(session):
    h = Harness(session, method1())
    h.feed(0, STEP_WINDOW, 2 * STEP_WINDOW + 1)  # the last is one beyond the window
    assert h.loop.last_k == STEP_WINDOW
    h.feed(2 * STEP_WINDOW + 2, 2 * STEP_WINDOW + 3)  # a frozen agent thawing: one lost
    assert h.answered_steps(4) == [0, STEP_WINDOW, 2 * STEP_WINDOW + 2, 2 * STEP_WINDOW + 3]
    assert h.loop.drops.as_dict() == {"future-step": 1}


def test_a_repeated_forged_step_never_moves_the_agent(session):
    h = Harness(session, method1())
    h.feed(0, 10**9, 10**9, 10**9, 1)
    assert h.answered_steps(2) == [0, 1]
    assert h.loop.drops.as_dict() == {"future-step": 3}


def test_a_forged_first_reading_costs_one_real_one(session):
    h = Harness(session, method1())  # a new or restarted agent: any first step is taken
    h.feed(10**12, 0, 10**12, 1, 2, 3)
    assert h.answered_steps(4) == [10**12, 1, 2, 3]
    assert h.loop.drops.as_dict() == {"stale": 2}


def test_once_confirmed_a_jump_back_is_stale(session):
    h = Harness(session, method1())
    h.feed(1000, 1001, 5, 6, 7, 1002)
    assert h.answered_steps(3) == [1000, 1001, 1002]
    assert h.loop.drops.as_dict() == {"stale": 3}


def test_stale_and_malformed_readings_are_counted_and_reported(session):
    h = Harness(session, method1())
    h.feed(0, 1, 1, 0)  # stale readings are counted, and reported with the next event
    h.loop.on_payload(b"\x81\x91\x01\x01")  # a map keyed by a list
    assert h.reports == [{"decode": 1, "stale": 2}]
    h.feed(1)
    h.loop.final_report()
    assert h.reports[-1] == {"stale": 1}
    h.loop.final_report()
    assert len(h.reports) == 2, "nothing new: no event"


@pytest.mark.parametrize("method", [1, 2])
def test_a_restarted_agent_accepts_its_first_reading_and_rejoins_at_its_phase(session, method):
    config = RunConfig(run_id=RUN, method=method, n_agents=3, beta="time-decrease")
    h = Harness(session, create_controller(config, 1))
    assert h.loop.last_k == -1
    h.feed(700, 701)
    assert h.answered_steps(2) == [700, 701]
    deadline = time.monotonic() + 5.0
    while len(h.telemetry) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert [t.tau for t in h.telemetry] == [phase(PHASE0, k, config.eta) for k in (700, 701)]


@pytest.mark.parametrize("method", [1, 2])
def test_tau_comes_from_k_and_phase0_not_from_a_count_of_readings(method):
    """A controller that saw every reading and one that sees only the last agree on tau
    (and, for the stateless Method 1, on the command)."""
    config = RunConfig(run_id=RUN, method=method, n_agents=3)
    always = create_controller(config, 1)
    restarted = create_controller(config, 1)
    for k in range(0, 250):
        command, telemetry = always(Sensor.decode(reading(k)))
    late_command, late_telemetry = restarted(Sensor.decode(reading(249)))
    assert late_telemetry.tau == telemetry.tau == phase(PHASE0, 249, config.eta)
    if method == 1:
        assert late_command == command
