"""The live Foxglove view: Foxglove's WebSocket server (foxglove-sdk) advertises our channels with
Foxglove's well-known schemas, and streams them once a client subscribes.

The client is written here from Foxglove's WebSocket protocol spec (foxglove/ws-protocol,
docs/spec.md: subprotocol ``foxglove.websocket.v1``, which the SDK's server speaks as
``foxglove.sdk.v1``; the client offers both, as the Foxglove app does; JSON text frames ``serverInfo`` and
``advertise`` with each channel's topic, encoding and schemaName; ``subscribe`` answered by binary
``messageData`` frames, opcode 0x01, subscription id u32 LE, log time u64 LE, payload) on a raw
socket, not with the SDK that serves, so the two are not checked against themselves."""
from __future__ import annotations

import base64
import json
import os
import socket
import struct
import time

import numpy as np
import pytest

from mission.frames import GeoPoint
from mission.sim.foxglove_live import LiveView


class WsClient:
    def __init__(self, port: int):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                           f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                           "Sec-WebSocket-Protocol: foxglove.sdk.v1, foxglove.websocket.v1\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        assert b" 101 " in head.split(b"\r\n")[0], head
        assert b"foxglove.sdk.v1" in head or b"foxglove.websocket.v1" in head

    def _exact(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            assert chunk, "server closed"
            buf += chunk
        return buf

    def frame(self) -> tuple[int, bytes]:
        b0, b1 = self._exact(2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", self._exact(2))[0]
        elif n == 127:
            n = struct.unpack(">Q", self._exact(8))[0]
        return b0 & 0x0F, self._exact(n)

    def send_text(self, text: str) -> None:
        data, mask = text.encode(), os.urandom(4)
        head = bytes([0x81]) + (bytes([0x80 | len(data)]) if len(data) < 126 else bytes([0x80 | 126]) + struct.pack(">H", len(data)))
        self.sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))


class _Plan:
    duration = 4.0
    hook = np.array([[0.0, 0.0, 0.3], [2.0, 0.0, 0.3]])

    def robot(self, i):
        y = 0.7 if i == 1 else -0.7
        return type("R", (), {"sample": staticmethod(lambda t: (np.array([0.5 * t, y, 1.5]), None, 0.0))})()


def _truth(t: float) -> dict:
    return {"t": t, "robots": {f"robot{i}": {"position": [0.1, 0.7 if i == 1 else -0.7, 1.5], "yaw": 0.0}
                               for i in (1, 2)},
            "rope": {"points": [[0.1, 0.7, 1.38], [0.1, 0.0, 0.9], [0.1, -0.7, 1.38]]},
            "litter": {"position": [1.0, 0.0, 0.0]}}


@pytest.mark.slow
def test_live_view_advertises_foxglove_schemas_and_streams_them():
    view = LiveView(0, GeoPoint(37.4125, -6.0011, 10.0), _Plan())
    try:
        client = WsClient(view.port)
        channels = {}
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and len(channels) < 6:
            op, data = client.frame()
            if op == 1:
                msg = json.loads(data)
                if msg.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
        assert {t: (c["schemaName"], c["encoding"]) for t, c in channels.items()} == {
            "/tf": ("foxglove.FrameTransform", "protobuf"),
            "/robot1/fix": ("foxglove.LocationFix", "protobuf"), "/robot2/fix": ("foxglove.LocationFix", "protobuf"),
            "/scene/rope_true": ("foxglove.SceneUpdate", "protobuf"), "/scene/litter": ("foxglove.SceneUpdate", "protobuf"),
            "/scene/plan": ("foxglove.SceneUpdate", "protobuf")}
        client.send_text(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channels["/tf"]["id"]}]}))
        time.sleep(0.3)
        for k in range(5):
            view.on_truth(_truth(1.8e9 + 0.2 * k))
            time.sleep(0.12)
        got = None
        deadline = time.monotonic() + 5
        while got is None and time.monotonic() < deadline:
            op, data = client.frame()
            if op == 2 and data[0] == 0x01:
                sub, log_time = struct.unpack("<IQ", data[1:13])
                got = (sub, log_time, data[13:])
        assert got is not None and got[0] == 7 and len(got[2]) > 10
    finally:
        view.close()
