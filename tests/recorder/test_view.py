"""Live viewing (recorder.view): a real WebSocket client (the ``websockets`` package,
subprotocol foxglove.sdk.v1) subscribes to /scene on a run's Foxglove server and decodes
the SceneUpdate messages with the schema the server advertises."""

from __future__ import annotations

import asyncio
import base64
import json
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import websockets
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from bus.runconfig import RunConfig
from deploy import run_swarm
from deploy.inproc import run_inproc
from recorder.foxglove import SCENE_TOPIC
from recorder.log import read_log
from recorder.view import LiveView, ViewError, check_view_port

RUN_SWARM = Path(__file__).resolve().parents[2] / "deploy" / "run_swarm.py"
SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01  # server binary opcode: subscription id u32, log time u64, payload


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _scenes(url: str, count: int, timeout: float, connected: threading.Event | None):
    """(log time, step, SceneUpdate) of the first ``count`` /scene messages a subscriber
    gets (fewer if the server goes first), reconnecting until the server is there."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            ws = await websockets.connect(url, subprotocols=[SUBPROTOCOL], open_timeout=2)
            break
        except (TimeoutError, OSError, websockets.InvalidHandshake):
            if time.monotonic() > deadline:
                raise AssertionError(f"no Foxglove server on {url} within {timeout:g} s") from None
            await asyncio.sleep(0.1)
    got, decode = [], None
    async with ws:
        assert ws.subprotocol == SUBPROTOCOL
        if connected is not None:
            connected.set()
        while len(got) < count and time.monotonic() < deadline:
            try:
                frame = await asyncio.wait_for(ws.recv(), deadline - time.monotonic())
            except (TimeoutError, websockets.ConnectionClosed):
                break
            if isinstance(frame, str):
                message = json.loads(frame)
                for channel in message.get("channels", ()) if message["op"] == "advertise" else ():
                    if channel["topic"] == SCENE_TOPIC and decode is None:
                        assert channel["encoding"] == "protobuf"
                        schema = Schema(
                            id=1,
                            name=channel["schemaName"],
                            encoding=channel["schemaEncoding"],
                            data=base64.b64decode(channel["schema"]),
                        )
                        decode = DecoderFactory().decoder_for("protobuf", schema)
                        subscribe = {"id": 1, "channelId": channel["id"]}
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [subscribe]}))
            elif frame[0] == MESSAGE_DATA:
                subscription, log_time = struct.unpack_from("<IQ", frame, 1)
                assert subscription == 1
                scene = decode(frame[13:])
                meta = {kv.key: kv.value for kv in scene.entities[-1].metadata}
                got.append((log_time, int(meta["k"]), scene))
    return got


def scenes(url, count, timeout=60.0, connected=None):
    return asyncio.run(_scenes(url, count, timeout, connected))


def check_increasing(got, n_agents):
    ks = [k for _, k, _ in got]
    assert ks == sorted(set(ks)), ks  # increasing steps, none twice
    for _, _, scene in got:
        assert [e.id for e in scene.entities] == [f"rover/{i}" for i in range(n_agents)] + ["shape"]
        assert all(len(e.arrows) == 1 and len(e.lines) == 3 for e in scene.entities[:n_agents])


def test_an_in_process_run_serves_its_scenes_live(tmp_path):
    config = RunConfig(run_id="live", n_agents=3, steps=3000, method=2, beta="constant")
    with LiveView(0) as live:
        connected, result = threading.Event(), {}
        client = threading.Thread(
            target=lambda: result.setdefault("got", scenes(live.url, 5, 60, connected))
        )
        client.start()
        assert connected.wait(30), "the client did not connect"
        run_inproc(config, tmp_path / "live.mcap", live=live)
        client.join(60)
    got = result["got"]
    assert len(got) == 5
    check_increasing(got, 3)
    # what was served is what the log holds, step for step
    logged = {m.log_time: m.data for m in read_log(tmp_path / "live.mcap").on(SCENE_TOPIC)}
    for log_time, k, scene in got:
        assert log_time == round(k * config.dt * 1e9)
        assert scene.SerializeToString() == logged[log_time]


def test_a_run_without_viewing_channels_in_its_log_still_serves_them_live(tmp_path):
    config = RunConfig(run_id="live", n_agents=3, steps=3000)
    with LiveView(0) as live:
        connected, result = threading.Event(), {}
        client = threading.Thread(
            target=lambda: result.setdefault("got", scenes(live.url, 3, 60, connected))
        )
        client.start()
        assert connected.wait(30), "the client did not connect"
        run_inproc(config, tmp_path / "live.mcap", live=live, viewing=False)
        client.join(60)
    check_increasing(result["got"], 3)
    assert len(result["got"]) == 3
    topics = {m.topic for m in read_log(tmp_path / "live.mcap").messages}
    assert not topics & {SCENE_TOPIC, "/events", "/metrics"} and topics


def test_a_busy_port_is_refused_before_anything_starts(tmp_path, capsys):
    with LiveView(0) as live:
        port = live.port
        with pytest.raises(ViewError, match=f"{live.port}"):
            check_view_port(live.port)
        with pytest.raises(ViewError, match=f"{live.port}"):
            LiveView(live.port)
        with pytest.raises(SystemExit) as exit_:
            run_swarm.main(["--agents", "3", "--steps", "10", "--no-progress",
                            "--out", str(tmp_path / "busy.mcap"), "--view", str(port)])  # fmt: skip
    assert exit_.value.code == 2
    assert f"--view: cannot serve on 127.0.0.1:{port}" in capsys.readouterr().err
    assert not (tmp_path / "busy.mcap").exists()


@pytest.mark.processes
def test_a_swarm_run_serves_its_scenes_live(tmp_path):
    port = free_port()
    out = tmp_path / "swarm.mcap"
    launcher = subprocess.Popen(
        [sys.executable, str(RUN_SWARM), "--agents", "3", "--clock", "realtime", "--rate", "20",
         "--steps", "100", "--no-progress", "--no-eval", "--out", str(out),
         "--view", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        got = scenes(f"ws://127.0.0.1:{port}", 20)
    finally:
        stdout, stderr = launcher.communicate(timeout=120)
    assert launcher.returncode == 0, stdout + stderr
    assert len(got) == 20, f"{len(got)} scenes\n{stdout}{stderr}"
    check_increasing(got, 3)
    assert len(list(read_log(out).on(SCENE_TOPIC))) == 101  # and the log has one a step
