"""A hostile or curious node for the secure-profile tests, run as its own process.

python tests/bus/secure_probe.py connect --connect EP [--zenoh-config F] --run RUN
    exit 0 if it reached the world (saw its liveliness token), 1 if not, printing why.
python tests/bus/secure_probe.py attack --connect EP [--zenoh-config F] --run RUN
    --as-agent I --victims J,K [--forge-at K]
    waits (30 s) for the world, subscribes to agent I's sensor, answers every reading
    with a command for each victim (the reading's k, a large displacement), once
    publishes a forged run-end event at step --forge-at, and leaves when the world's
    token goes; prints one JSON line of counts.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import zenoh

from bus import keys
from bus.messages import Command, Event, Sensor


def open_client(args: argparse.Namespace, deadline: float) -> zenoh.Session | None:
    while True:
        conf = zenoh.Config.from_file(args.zenoh_config) if args.zenoh_config else zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            if time.monotonic() > deadline:
                print(f"cannot open: {' '.join(str(exc).split())[:300]}", flush=True)
                return None
            time.sleep(0.2)


def world_seen(session: zenoh.Session, run: str, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        replies = list(session.liveliness().get(keys.world_token(run), timeout=0.5))
        if any(r.ok is not None for r in replies):
            return True
        time.sleep(0.1)
    return False


def connect(args: argparse.Namespace) -> int:
    session = open_client(args, time.monotonic() + args.wait)
    if session is None:
        return 1
    with session:
        if world_seen(session, args.run, 2.0):
            print("connected: the world's token seen", flush=True)
            return 0
    print("opened, but the world's token was never seen", flush=True)
    return 1


def attack(args: argparse.Namespace) -> int:
    session = open_client(args, time.monotonic() + args.wait)
    if session is None:
        return 1
    victims = [int(v) for v in args.victims.split(",")]
    counts = {"readings": 0, "forged_cmds": 0, "forged_events": 0}
    lock = threading.Lock()
    gone = threading.Event()

    with session:
        pubs = {j: session.declare_publisher(keys.cmd(args.run, j)) for j in victims}
        events = session.declare_publisher(keys.event(args.run))

        def on_sensor(sample: zenoh.Sample) -> None:
            reading = Sensor.decode(sample.payload.to_bytes())
            forged = Command(reading.k, (0.5, 0.5)).encode()
            with lock:
                counts["readings"] += 1
                for pub in pubs.values():
                    pub.put(forged)
                    counts["forged_cmds"] += 1
                if args.forge_at is not None and reading.k >= args.forge_at:
                    if not counts["forged_events"]:
                        events.put(Event("run-end", reading.k, None, "forged").encode())
                        counts["forged_events"] += 1

        def on_world(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.DELETE:
                gone.set()

        watch = session.liveliness().declare_subscriber(
            keys.world_token(args.run), on_world, history=True
        )
        sensor = session.declare_subscriber(keys.sensor(args.run, args.as_agent), on_sensor)
        gone.wait(args.wait + 120)
        sensor.undeclare()
        watch.undeclare()
    print(json.dumps(counts), flush=True)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("action", choices=("connect", "attack"))
    parser.add_argument("--connect", required=True)
    parser.add_argument("--zenoh-config", default=None)
    parser.add_argument("--run", required=True)
    parser.add_argument("--wait", type=float, default=3.0)
    parser.add_argument("--as-agent", type=int, default=1)
    parser.add_argument("--victims", default="0")
    parser.add_argument("--forge-at", type=int, default=None)
    args = parser.parse_args()
    return connect(args) if args.action == "connect" else attack(args)


if __name__ == "__main__":
    sys.exit(main())
