"""The stop flag in real processes: a SIGTERM or SIGINT that lands while the main thread
is inside the flag's own wait stops the process every time."""

import signal
import subprocess
import sys

import pytest
from conftest import DEADLINE, wait_for

pytestmark = pytest.mark.processes

# A node's loop at its tightest: the main thread is inside wait() nearly all the time, so
# a signal's handler nearly always runs there. A handler that set a threading.Event hung
# about one such process in 40 (the Event's lock was held by the wait it interrupted).
# Each waits on its stdin until every one has started (so that a hundred loops do not
# spin while the rest start), then says it is in its loop.
WAITER = """
import sys
from bus.stopflag import StopFlag
flag = StopFlag.install()
print("ready", flush=True)
sys.stdin.readline()
print("looping", flush=True)
while not flag.wait(0.0001):
    pass
print("stopped by", flag.signal, flush=True)
"""
PROCESSES = 100


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_inside_the_wait_stops_every_process(signum):
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", WAITER],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        for _ in range(PROCESSES)
    ]
    try:
        for proc in procs:
            assert proc.stdout.readline() == "ready\n"
        for proc in procs:
            proc.stdin.write("go\n")
            proc.stdin.flush()
        for proc in procs:
            assert proc.stdout.readline() == "looping\n"
        for proc in procs:
            proc.send_signal(signum)
        wait_for(lambda: all(p.poll() is not None for p in procs), "every waiter stopped")
        said = [p.communicate(timeout=DEADLINE)[0] for p in procs]
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert said == [f"stopped by {int(signum)}\n"] * PROCESSES
    assert [p.returncode for p in procs] == [0] * PROCESSES
