"""A client of a run's bus that is none of its nodes, for the isolation tests.

    python intruder.py MODE PORT RUN [SECONDS] [RATE]

It connects to the world's hub on 127.0.0.1:PORT as a Zenoh client (retrying until the
world listens, at most 30 s), prints ``connected``, then, by MODE:

- ``stuck``: subscribes to ``swarm/**`` and sits 30 s in the callback of each sample;
- ``slow``: subscribes to ``swarm/**`` and reads one sample a second from its channel;
- ``deaf``: subscribes to ``swarm/**`` with a channel it never reads;
- ``flood-key`` / ``flood-cmd``: puts RATE small msgpack maps a second (default 100,000)
  on a key of the run no node uses / on agent 0's ``cmd`` key;
- ``giant``: puts 30 messages of 10 MB on agent 0's ``cmd`` key;
- ``impostor``: claims agent 2 (its liveliness token) and answers agent 2's readings
  with commands of its own.

It stops after SECONDS (default 12) and prints ``sent N`` (what it put) or ``received N``.
Bounded in time: the test kills it by its pid at the latest when the run is over.
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import replace

import msgpack
import zenoh

from bus import keys
from bus.messages import Command, Sensor
from bus.session import open_session, spoke_config


def connect(port: int) -> zenoh.Session:
    deadline = time.monotonic() + 30.0
    while True:
        try:
            # small socket buffers: its links fill within a second once it stops reading
            return open_session(replace(spoke_config(port, mode="client"), tcp_buffer=65536))
        except Exception:  # noqa: BLE001 - a client raises while nobody listens yet
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def flood(session: zenoh.Session, key: str, rate: float, seconds: float) -> int:
    """``rate`` puts a second on ``key``, in bursts of 1 ms, for ``seconds``."""
    payload = msgpack.packb({"k": 1, "v": [0.5, 0.25], "junk": "x" * 16})
    publisher = session.declare_publisher(key)
    sent, start = 0, time.monotonic()
    while (now := time.monotonic()) - start < seconds:
        due = int((now - start) * rate)
        while sent < due:
            publisher.put(payload)
            sent += 1
        time.sleep(0.001)
    return sent


def main(mode: str, port: int, run: str, seconds: float, rate: float) -> None:
    session = connect(port)
    print("connected", flush=True)
    count = 0
    if mode == "stuck":
        got = threading.Event()

        def stuck(_sample: zenoh.Sample) -> None:
            if not got.is_set():
                got.set()
                print("stuck", flush=True)
            time.sleep(30.0)

        session.declare_subscriber("swarm/**", stuck)
        got.wait(seconds)
        time.sleep(seconds)
    elif mode in ("slow", "deaf"):
        sub = session.declare_subscriber("swarm/**", zenoh.handlers.FifoChannel(256))
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if mode == "slow" and sub.try_recv() is not None:
                count += 1
            time.sleep(1.0)
    elif mode == "flood-key":
        count = flood(session, f"swarm/{run}/nobody/uses/this", rate, seconds)
    elif mode == "flood-cmd":
        count = flood(session, keys.cmd(run, 0), rate, seconds)
    elif mode == "giant":
        big = b"\x00" * (10 << 20)
        for _ in range(30):
            session.put(keys.cmd(run, 0), big)
            count += 1
    elif mode == "impostor":
        session.liveliness().declare_token(keys.agent_token(run, 2))
        pub = session.declare_publisher(keys.cmd(run, 2))
        sub = session.declare_subscriber(keys.sensor(run, 2), zenoh.handlers.RingChannel(16))
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.001)
                continue
            reading = Sensor.decode(sample.payload.to_bytes())
            pub.put(Command(k=reading.k, v=(1.0, -1.0)).encode())
            count += 1
    else:
        raise SystemExit(f"unknown mode {mode!r}")
    print(f"{'received' if mode in ('slow',) else 'sent'} {count}", flush=True)
    sys.stdout.flush()
    session.close()


if __name__ == "__main__":
    argv = sys.argv[1:]
    main(
        argv[0],
        int(argv[1]),
        argv[2],
        float(argv[3]) if len(argv) > 3 else 12.0,
        float(argv[4]) if len(argv) > 4 else 100_000.0,
    )
