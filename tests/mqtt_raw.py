"""A bare MQTT 3.1.1 publisher on a TCP socket: CONNECT, then QoS 0 PUBLISH packets written in
bursts. It is what the flood of ``tests/test_mqtt_fuzz.py`` sends with, so the flood costs the
test machine little CPU of its own: a paho client (our ``MqttLink``) spends tens of microseconds
of Python per message and on 2 shared cores handed the broker ~800 of the 2,000 msg/s asked
for, while taking the CPU that ``icsrl fly``, whose setpoint gaps the flood is there to measure,
needs. A real flood comes from the network, not from the vehicle's own computer.

Plain TCP with a user name and password (the test broker's set-up, ``tests/mosquitto.py``); no
TLS, no QoS 1, no reading beyond the CONNACK (a QoS 0 publisher is sent nothing else but pings,
and keep-alive is off).
"""

from __future__ import annotations

import socket
import time

from icsrl_mav.link.mqtt import MqttConfig

FLUSH_S = 0.005
"""Packets queued for longer than this are written on the next publish (the flood publishes in
10 ms bursts, so each burst goes out as one write)."""
FLUSH_BYTES = 64 * 1024


def _length(n: int) -> bytes:
    """MQTT's variable-length remaining length."""
    out = bytearray()
    while True:
        n, digit = divmod(n, 128)
        out.append(digit | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _string(text: str | bytes) -> bytes:
    data = text.encode() if isinstance(text, str) else text
    return len(data).to_bytes(2, "big") + data


def connect_packet(client_id: str, username: str | None, password: str | None) -> bytes:
    flags = 0x02 | (0x80 if username is not None else 0) | (0x40 if password is not None else 0)  # clean session
    body = _string("MQTT") + bytes([4, flags]) + (0).to_bytes(2, "big") + _string(client_id)  # keep-alive off
    body += (_string(username) if username is not None else b"") + (_string(password) if password is not None else b"")
    return b"\x10" + _length(len(body)) + body


def publish_packet(topic: str, payload: bytes) -> bytes:
    """A QoS 0 PUBLISH (no packet id)."""
    body = _string(topic) + payload
    return b"\x30" + _length(len(body)) + body


class RawPublisher:
    """``publish(topic, payload)`` as ``MqttLink.publish`` takes it (QoS 0 only), written in bursts;
    ``sent`` counts the messages written to the broker's socket, ``dropped_outgoing`` is always 0
    (a write blocks instead: the kernel's buffer is the outbox)."""

    def __init__(self, url: str, client_id: str = "icsrl-fuzz-flood-raw") -> None:
        config = MqttConfig.from_url(url)
        if config.tls:
            raise ValueError("RawPublisher speaks plain TCP only")
        self.sock = socket.create_connection((config.host, config.port), timeout=5.0)
        self.sock.sendall(connect_packet(client_id, config.username, config.password))
        ack = self.sock.recv(4)
        if len(ack) != 4 or ack[0] != 0x20 or ack[3] != 0:
            raise ConnectionError(f"MQTT broker refused the raw publisher: CONNACK {ack.hex()}")
        self.sock.settimeout(None)
        self.sent = 0
        self.dropped_outgoing = 0
        self._buffer = bytearray()
        self._queued = 0
        self._first_queued_s = 0.0

    def publish(self, topic: str, payload: bytes, qos: int = 0, retain: bool = False) -> None:
        if qos != 0 or retain:
            raise ValueError("RawPublisher sends QoS 0, not retained, only")
        now = time.monotonic()
        if self._queued and (now - self._first_queued_s > FLUSH_S or len(self._buffer) > FLUSH_BYTES):
            self.flush()
        if not self._queued:
            self._first_queued_s = now
        self._buffer += publish_packet(topic, payload)
        self._queued += 1

    def flush(self) -> None:
        if self._buffer:
            self.sock.sendall(self._buffer)
            self.sent += self._queued
            self._buffer.clear()
            self._queued = 0

    def close(self) -> None:
        try:
            self.flush()
            self.sock.sendall(b"\xe0\x00")  # DISCONNECT
        except OSError:
            pass
        self.sock.close()
