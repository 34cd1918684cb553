"""A Foxglove WebSocket client of our own, for the view's tests and benchmark.

It speaks the protocol's JSON control messages and its binary MessageData frames (opcode 1,
subscription id u32, log time u64, payload), with `websockets`. foxglove-sdk 0.30 accepts the
protocol under its new name, `foxglove.sdk.v1`, which Foxglove states is identical to
`foxglove.websocket.v1`; the client offers both, the old name first.
"""
from __future__ import annotations

import json
import re
import struct
import threading
import time
from contextlib import ExitStack
from typing import Any

from websockets.sync.client import connect

SUBPROTOCOLS = ['foxglove.websocket.v1', 'foxglove.sdk.v1']
URL_LINE = re.compile(r'at (ws://127\.0\.0\.1:\d+)')


class FoxgloveClient:
    """Connects, collects the advertisements, subscribes by topic, and keeps every message
    (log time, payload) per topic from a reader thread (``read=False``: a client that never
    reads, so its socket backs up)."""

    def __init__(self, url: str, read: bool = True, timeout: float = 10.0) -> None:
        self.exit = ExitStack()
        self.ws = self.exit.enter_context(connect(url, subprotocols=SUBPROTOCOLS, max_size=None,
                                                  max_queue=None if read else 1, open_timeout=timeout))
        self.channels: dict[str, dict[str, Any]] = {}
        self.server_info: dict[str, Any] = {}
        self.by_sub: dict[int, str] = {}
        self.messages: dict[str, list[tuple[int, bytes]]] = {}
        self.read = read
        self.lock = threading.Lock()
        self.reader: threading.Thread | None = None

    def wait_channels(self, topics: list[str], timeout: float = 20.0) -> None:
        end = time.monotonic() + timeout
        while not set(topics) <= set(self.channels):
            left = end - time.monotonic()
            assert left > 0, f'advertised {sorted(self.channels)}, not all of {topics}'
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                continue
            self._control(frame)

    def _control(self, frame: str | bytes) -> None:
        if isinstance(frame, bytes):
            return
        msg = json.loads(frame)
        if msg['op'] == 'serverInfo':
            self.server_info = msg
        elif msg['op'] == 'advertise':
            self.channels.update({c['topic']: c for c in msg['channels']})

    def subscribe(self, topics: list[str]) -> None:
        subs = []
        for topic in topics:
            sid = len(self.by_sub) + 1
            self.by_sub[sid] = topic
            self.messages[topic] = []
            subs.append({'id': sid, 'channelId': self.channels[topic]['id']})
        self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
        if self.read:
            self.reader = threading.Thread(target=self._read, daemon=True)
            self.reader.start()

    def _read(self) -> None:
        try:
            for frame in self.ws:
                if isinstance(frame, bytes) and frame[:1] == b'\x01':
                    sid, log_time = struct.unpack_from('<IQ', frame, 1)
                    with self.lock:
                        self.messages[self.by_sub[sid]].append((log_time, frame[13:]))
                else:
                    self._control(frame)
        except Exception:  # noqa: BLE001 - the connection closed
            pass

    def received(self, topic: str) -> list[tuple[int, bytes]]:
        with self.lock:
            return list(self.messages.get(topic, []))

    def close(self) -> None:
        self.exit.close()
        if self.reader is not None:
            self.reader.join(timeout=5.0)
