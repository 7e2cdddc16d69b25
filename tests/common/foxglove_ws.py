"""A minimal client of the Foxglove WebSocket protocol: what the Foxglove app does to show
a channel, written from the protocol spec (foxglove/ws-protocol, docs/spec.md).

The foxglove-sdk server accepts only the subprotocol name ``foxglove.sdk.v1`` (the spec's
``foxglove.websocket.v1`` renamed, the messages unchanged), so that is what we offer.

Text frames are JSON with an ``op``; the server sends ``serverInfo`` and ``advertise``
(channels: id, topic, encoding, schemaName, schema). The client sends ``subscribe``
(subscription id, channel id); the server answers with binary Message Data frames:
opcode 0x01, uint32 subscription id, uint64 log time (ns), payload (little endian).
"""

from __future__ import annotations

import json
import struct
import time
from contextlib import ExitStack

from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


class FoxgloveClient:
    def __init__(self, url: str, timeout_s: float = 10.0):
        self._stack = ExitStack()
        self.ws = self._stack.enter_context(connect(url, subprotocols=[SUBPROTOCOL],
                                                    open_timeout=timeout_s, max_size=None))
        self.server_info: dict | None = None
        self.channels: dict[str, dict] = {}  # topic -> advertised channel
        self._subs: dict[int, str] = {}
        self._next_sub = 1

    def close(self) -> None:
        self._stack.close()

    def _handle_text(self, text: str) -> None:
        msg = json.loads(text)
        if msg["op"] == "serverInfo":
            self.server_info = msg
        elif msg["op"] == "advertise":
            for ch in msg["channels"]:
                self.channels[ch["topic"]] = ch
        elif msg["op"] == "unadvertise":
            gone = set(msg["channelIds"])
            self.channels = {t: c for t, c in self.channels.items() if c["id"] not in gone}

    def wait_channels(self, *topic_names: str, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not set(topic_names) <= set(self.channels):
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"channels {topic_names} not advertised; have "
                                     f"{sorted(self.channels)}")
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                continue
            if isinstance(frame, str):
                self._handle_text(frame)

    def subscribe(self, topic: str) -> int:
        sub_id = self._next_sub
        self._next_sub += 1
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sub_id, "channelId": self.channels[topic]["id"]}]}))
        self._subs[sub_id] = topic
        return sub_id

    def messages(self, timeout_s: float = 10.0):
        """(topic, log_time_ns, payload bytes) of subscribed channels as they arrive,
        until ``timeout_s`` passes without one."""
        while True:
            try:
                frame = self.ws.recv(timeout=timeout_s)
            except TimeoutError:
                return
            if isinstance(frame, str):
                self._handle_text(frame)
                continue
            if frame[0] != MESSAGE_DATA:
                continue
            sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
            yield self._subs.get(sub_id, f"#{sub_id}"), log_time, bytes(frame[13:])
