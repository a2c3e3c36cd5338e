"""The stop flag within one process: set by another thread, it wakes every wait at once
and stays set."""

import threading
import time

from bus.stopflag import StopFlag


def test_set_from_another_thread_wakes_every_wait_at_once():
    flag = StopFlag()
    assert not flag.wait(0.01) and not flag.is_set()
    woken: list[float] = []

    def waiter() -> None:
        flag.wait(60.0)
        woken.append(time.monotonic())

    threads = [threading.Thread(target=waiter) for _ in range(3)]
    for thread in threads:
        thread.start()
    time.sleep(0.05)
    set_at = time.monotonic()
    flag.set()
    for thread in threads:
        thread.join(30.0)
    assert len(woken) == 3 and max(woken) - set_at < 10.0  # not the 60 s of the wait
    assert flag.wait(60.0) and flag.is_set()  # it stays set
