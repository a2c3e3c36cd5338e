"""What the viewing channels cost: the recorder's CPU per step, and --view's live server.

    python benchmarks/bench_view.py [--steps 1000] [--agents 30] [--pairs 2]

1. The recorder's core (recorder.record.core.Recorder: the checks, the lockstep step order and
   the MCAP writer, no bus) takes the messages of an N-agent Method 2 run in their bus
   order, without and with the viewing channels (recorder.view.foxglove), in turns; the CPU
   seconds per step (process time, the best of 3) and the log's bytes per step. Also
   the same with each trail at its full 1/eta positions instead of TRAIL_POINTS samples.
2. A lockstep swarm of N agent processes (world, recorder, agents on Zenoh), without
   --view and with --view and one WebSocket client (subscribed to /scene, /events and
   /metrics, reading everything) connected, in ``--pairs`` pairs (the order alternates);
   steps per second as the world measured them, and the recorder process's CPU per step
   (its own figure, all threads: the live server's included). The bar: with --view, at
   least 90 % of the steps per second without it, in the same run of this script.

The machine's speed drifts within minutes here: pairs alternate so that drift hits both.
Exit status 1 if a swarm fails, or with --strict if the bar is missed.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import websockets
from results import record

from agents.runconfig import RunConfig
from deploy.inproc import run_inproc
from deploy.swarm import SwarmOptions, run_swarm
from recorder.logfile.log import LogWriter, read_log
from recorder.record.core import Recorder
from recorder.view.foxglove import TOPICS, TRAIL_POINTS, ViewBuilder

BAR_SHARE = 0.9


def core_cpu(config: RunConfig, messages: list, out: Path, views: ViewBuilder | None):
    """CPU seconds per step of the recorder's core taking ``messages``, and bytes per step."""
    start = time.process_time()
    with LogWriter(out, config, views=views) as writer:
        recorder = Recorder(writer, config, hold=0.0)
        for i, (topic, payload) in enumerate(messages):
            recorder.receive(topic, payload, None, float(i))
            if i % 64 == 0:
                recorder.poll(float(i))
        recorder.finish()
    seconds = time.process_time() - start
    return seconds / (config.steps + 1), out.stat().st_size / (config.steps + 1)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def client(url: str) -> int:
    """One Foxglove WebSocket client, subscribed to every viewing channel, reading all
    until the server goes; the number of messages it got."""
    for _ in range(1200):
        try:
            ws = await websockets.connect(url, subprotocols=["foxglove.sdk.v1"])
            break
        except OSError:
            await asyncio.sleep(0.05)
    else:
        return -1
    received = 0
    async with ws:
        try:
            while True:
                frame = await ws.recv()
                if isinstance(frame, str):
                    message = json.loads(frame)
                    if message["op"] == "advertise":
                        subscriptions = [
                            {"id": c["id"], "channelId": c["id"]}
                            for c in message["channels"]
                            if c["topic"] in TOPICS
                        ]
                        await ws.send(json.dumps({"op": "subscribe",
                                                  "subscriptions": subscriptions}))  # fmt: skip
                else:
                    received += 1
        except websockets.ConnectionClosed:
            pass
    return received


def recorder_cpu(logs: Path) -> float:
    """The recorder process's CPU seconds (all its threads: the live server's too)."""
    match = re.search(r"cpu ([0-9.]+) s", (logs / "recorder.log").read_text())
    return float(match.group(1)) if match else math.nan


def swarm_rate(config: RunConfig, out: Path, view: bool) -> tuple[float, float, int | None]:
    """Steps per second of one lockstep swarm run, the recorder's CPU ms a step, and
    with ``view`` how many messages the client got."""
    viewer = None
    options = SwarmOptions(progress=False)
    if view:  # the client in a process of its own, as a Foxglove app would be
        port = free_port()
        options = SwarmOptions(progress=False, view=port)
        viewer = subprocess.Popen([sys.executable, __file__, "--client", f"ws://127.0.0.1:{port}"],
                                  stdout=subprocess.PIPE, text=True)  # fmt: skip
    result = run_swarm(config, out, options)
    received = None
    if viewer is not None:
        received = int(viewer.communicate(timeout=30)[0].strip() or -1)
    if result.world_status != 0 or not result.run_seconds:
        raise SystemExit(f"swarm failed: see {result.logs}")
    if received is not None and received <= 0:
        raise SystemExit("the WebSocket client got nothing: the figure would be unfair")
    cpu = recorder_cpu(result.logs) / (config.steps + 1) * 1e3
    return config.steps / result.run_seconds, cpu, received


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--agents", type=int, default=30)
    parser.add_argument("--pairs", type=int, default=2, help="swarm pairs without/with --view")
    parser.add_argument("--strict", action="store_true", help="exit 1 when the bar is missed")
    parser.add_argument("--client", metavar="URL", help=argparse.SUPPRESS)  # the viewer
    args = parser.parse_args()
    if args.client:
        print(asyncio.run(client(args.client)))
        return 0
    n, steps = args.agents, args.steps
    config = RunConfig(run_id=f"view{n}", n_agents=n, steps=steps, method=2,
                       beta="achievement-decrease")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        run_inproc(config, tmp / "source.mcap", viewing=False)
        messages = [(m.topic, m.data) for m in read_log(tmp / "source.mcap").messages
                    if m.topic not in TOPICS]  # fmt: skip
        print(f"1. recorder core, N = {n}, {steps} steps, Method 2, {len(messages)} messages")
        cases = {
            "without viewing channels": lambda: None,
            f"with them (trail: {TRAIL_POINTS} samples)": lambda: ViewBuilder(config),
            "with them (trail: every step, 1/eta)": lambda: ViewBuilder(
                config, trail_points=round(1 / config.eta)
            ),
        }
        best: dict[str, tuple[float, float]] = {}
        for rep in range(3):
            for name, views in cases.items():
                cpu, size = core_cpu(config, messages, tmp / f"core{rep}.mcap", views())
                if name not in best or cpu < best[name][0]:
                    best[name] = (cpu, size)
        base = best["without viewing channels"][0]
        for name, (cpu, size) in best.items():
            print(f"   {name:<38} {cpu * 1e3:6.3f} ms CPU/step (+{(cpu - base) * 1e3:5.3f}) "
                  f"{size / 1e3:6.1f} kB/step")  # fmt: skip
        viewing = best[f"with them (trail: {TRAIL_POINTS} samples)"][0]
        record(f"recorder CPU per step, N = {n}, viewing channels", viewing * 1e3, "ms",
               baseline="without them", baseline_value=base * 1e3)  # fmt: skip

        print(f"2. lockstep swarm, N = {n}, {steps} steps: steps/s without and with --view "
              "(one client connected)")  # fmt: skip
        config = config.replace(method=1)  # the speed bar's configuration (bench_swarm)
        without, with_view, ratios = [], [], []
        for pair in range(args.pairs):
            rates = {}
            for view in (False, True) if pair % 2 == 0 else (True, False):  # drift: both ways
                rates[view] = swarm_rate(config, tmp / f"{pair}-{view}.mcap", view=view)
            (plain, plain_cpu, _), (viewed, viewed_cpu, received) = rates[False], rates[True]
            without.append(plain)
            with_view.append(viewed)
            ratios.append(viewed / plain)
            print(f"   pair {pair + 1}: {plain:5.0f} steps/s without ({plain_cpu:.2f} ms recorder "
                  f"CPU/step), {viewed:5.0f} with --view ({viewed_cpu:.2f} ms; {received} "
                  f"messages to the client): {viewed / plain:.0%}")  # fmt: skip
    plain, viewed = sum(without) / len(without), sum(with_view) / len(with_view)
    share = viewed / plain
    print(f"   mean: {plain:.0f} without, {viewed:.0f} with --view: {share:.0%}; median of "
          f"the pairs' ratios {statistics.median(ratios):.0%} (bar {BAR_SHARE:.0%})")  # fmt: skip
    record(f"swarm N = {n} with --view", viewed, "steps/s", baseline="without --view",
           baseline_value=plain, lower_is_better=False)  # fmt: skip
    if share < BAR_SHARE:
        print("   SLOW: under the bar (a loaded machine misses it now and then: run again)")
        return 1 if args.strict else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
