"""A real Foxglove WebSocket client for the viewing tests (the ``websockets`` package,
subprotocol foxglove.sdk.v1): it subscribes to /scene and decodes the SceneUpdate
messages with the schema the server advertises."""

from __future__ import annotations

import asyncio
import base64
import json
import socket
import struct
import threading
import time

import websockets
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from recorder.view.foxglove import SCENE_TOPIC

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
