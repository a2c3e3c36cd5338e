"""Direct Zenoh callbacks, on and off, with real sessions on loopback."""

import threading
import time

import pytest
import zenoh

from bus import keys
from bus.callbacks import ENV_SWITCH, direct, direct_supported
from bus.session import free_tcp_port, hub_config, open_session, spoke_config

pytestmark = pytest.mark.processes  # Zenoh sessions on loopback

RUN = "test-callbacks"


def _deliver(callback, count: int) -> None:
    """Put ``count`` samples from a hub to a spoke whose subscriber runs ``callback``."""
    port = free_tcp_port()
    seen = threading.Semaphore(0)

    def counting(sample: zenoh.Sample) -> None:
        callback(sample)
        seen.release()

    with open_session(hub_config(port)) as hub, open_session(spoke_config(port)) as spoke:
        subscriber = spoke.declare_subscriber(keys.sensor(RUN, 0), direct(counting))
        deadline = time.monotonic() + 5.0
        while not seen.acquire(timeout=0.01):  # the subscription propagates asynchronously
            assert time.monotonic() < deadline, "no sample reached the subscriber"
            hub.put(keys.sensor(RUN, 0), b"first")
        for _ in range(count):
            hub.put(keys.sensor(RUN, 0), b"next")
            assert seen.acquire(timeout=5.0), "a sample did not reach the subscriber"
        subscriber.undeclare()


def _threads_and_counts(count: int) -> tuple[set[bool], dict[int, list[int]]]:
    """Whether each call ran on a thread Python did not start (Zenoh's own), and the
    per-thread call counts a threading.local kept."""
    local = threading.local()  # lives in the thread state: reset if the state is dropped
    foreign: set[bool] = set()
    calls: dict[int, list[int]] = {}

    def callback(_sample: zenoh.Sample) -> None:
        local.calls = getattr(local, "calls", 0) + 1
        foreign.add(isinstance(threading.current_thread(), threading._DummyThread))
        calls.setdefault(threading.get_ident(), []).append(local.calls)

    _deliver(callback, count)
    assert threading.get_ident() not in calls
    assert sum(map(len, calls.values())) == count + 1
    return foreign, calls


def test_direct_callbacks_run_on_zenoh_threads_that_keep_their_state(monkeypatch):
    monkeypatch.delenv(ENV_SWITCH, raising=False)
    assert direct_supported()
    foreign, calls = _threads_and_counts(20)
    assert foreign == {True}, "ran on a Python thread, not Zenoh's"
    for counts in calls.values():  # one kept thread state per Zenoh thread: 1, 2, 3, ...
        assert counts == list(range(1, len(counts) + 1)), calls


@pytest.mark.parametrize("value", ["0", " 0 "])
def test_the_switch_turns_direct_callbacks_off(monkeypatch, value):
    monkeypatch.setenv(ENV_SWITCH, value)
    assert not direct_supported()
    foreign, _ = _threads_and_counts(5)
    assert foreign == {False}, "ran on a Zenoh thread although switched off"
    callback = direct(lambda _sample: None)
    assert callback.indirect


def test_other_values_keep_them_on(monkeypatch):
    monkeypatch.setenv(ENV_SWITCH, "1")
    assert direct_supported() and not direct(lambda _sample: None).indirect
