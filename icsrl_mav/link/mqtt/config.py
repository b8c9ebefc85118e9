"""One broker connection: the ``mqtt://`` / ``mqtts://`` URL as a :class:`MqttConfig` (TLS context
included), :func:`redact` for messages, and the QoS levels every part of :mod:`icsrl_mav.link.mqtt`
uses (QoS 1 for the status and its Last Will, QoS 0 for tracks, decisions and vehicle state).
"""

from __future__ import annotations

import os
import ssl
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qs, unquote, urlsplit

from icsrl_mav.errors import ConfigError

QOS_STREAM = 0
"""Tracks, decisions, vehicle state: a lost message is superseded by the next one."""
QOS_STATUS = 1
"""The retained status and its Last Will, and commands: must arrive."""
PASSWORD_ENV = "ICSRL_MQTT_PASSWORD"
"""Where the password is read from when the URL names a user but no password (keeps it off ``ps``)."""


@dataclass(frozen=True)
class MqttConfig:
    """One broker connection (``mqtt://[USER[:PASS]@]HOST[:PORT]/PREFIX[?ca=...]`` maps onto it)."""

    host: str
    port: int = 1883
    prefix: str = "icsrl"
    """Topic prefix: ``PREFIX/tracks/<ICAO>``, ``PREFIX/decisions``, ``PREFIX/vehicle``, ``PREFIX/status/<id>``."""
    username: str | None = None
    password: str | None = field(default=None, repr=False)
    tls: bool = False
    """TLS (``mqtts://``, default port 8883), verified against ``ca_file`` or the system's CAs."""
    ca_file: str | None = None
    cert_file: str | None = None
    """Client certificate (with ``key_file``) for brokers that require one."""
    key_file: str | None = None
    tls_insecure: bool = False
    """Skip the broker's host name check (self-signed test brokers only)."""
    client_id: str = ""
    """Empty: ``icsrl-<role>-<random>``."""
    keepalive_s: int = 10
    connect_timeout_s: float = 5.0
    backoff_first_s: float = 0.5
    backoff_max_s: float = 8.0
    inbox_size: int = 1_000
    """Received messages waiting for the fly loop; full, the oldest goes (0.2 s of a 5,000 msg/s flood)."""
    outbox_size: int = 1_000

    def __post_init__(self) -> None:
        if not self.host:
            raise ConfigError("MqttConfig: host is empty")
        if not 0 < self.port < 65536:
            raise ConfigError(f"MqttConfig: port must be in 1..65535, got {self.port}")
        if not self.prefix or any(c in self.prefix for c in "+#") or self.prefix.startswith("/"):
            raise ConfigError(f"MqttConfig: prefix {self.prefix!r} must be a topic path without + or #")
        if self.inbox_size < 1 or self.outbox_size < 1:
            raise ConfigError(
                f"MqttConfig: inbox_size and outbox_size must be >= 1, got {self.inbox_size}, {self.outbox_size}"
            )
        if self.keepalive_s < 1:
            raise ConfigError(f"MqttConfig: keepalive_s must be >= 1, got {self.keepalive_s}")
        if not 0 < self.backoff_first_s <= self.backoff_max_s:
            raise ConfigError(
                "MqttConfig: need 0 < backoff_first_s <= backoff_max_s, "
                f"got {self.backoff_first_s}, {self.backoff_max_s}"
            )
        if (self.cert_file is None) != (self.key_file is None):
            raise ConfigError("MqttConfig: cert_file and key_file go together")

    @classmethod
    def from_url(cls, url: str, **overrides: Any) -> MqttConfig:
        """Parse ``mqtt://`` or ``mqtts://[USER[:PASS]@]HOST[:PORT]/PREFIX[?ca=F&cert=F&key=F&insecure=1&client_id=X]``.

        A user without a password in the URL takes it from ``$ICSRL_MQTT_PASSWORD``.
        """
        parts = urlsplit(url)
        if parts.scheme not in ("mqtt", "mqtts"):
            raise ConfigError(f"{url!r}: expected mqtt://[USER:PASS@]HOST:PORT/PREFIX (or mqtts:// for TLS)")
        try:
            port = parts.port
        except ValueError as exc:
            raise ConfigError(f"{redact(url)}: bad port ({exc})") from None
        tls = parts.scheme == "mqtts"
        query = {k: v[-1] for k, v in parse_qs(parts.query, keep_blank_values=True).items()}
        unknown = set(query) - {"ca", "cert", "key", "insecure", "client_id"}
        if unknown:
            raise ConfigError(
                f"{redact(url)}: unknown option(s) {sorted(unknown)}; known: ca, cert, key, insecure, client_id"
            )
        if not tls and query.keys() & {"ca", "cert", "key", "insecure"}:
            raise ConfigError(f"{redact(url)}: TLS options need mqtts://")
        username = unquote(parts.username) if parts.username else None
        password = unquote(parts.password) if parts.password is not None else None
        if username is not None and password is None:
            password = os.environ.get(PASSWORD_ENV)
        values: dict[str, Any] = {
            "host": parts.hostname or "",
            "port": port or (8883 if tls else 1883),
            "prefix": parts.path.strip("/") or "icsrl",
            "username": username,
            "password": password,
            "tls": tls,
            "ca_file": query.get("ca"),
            "cert_file": query.get("cert"),
            "key_file": query.get("key"),
            "tls_insecure": query.get("insecure", "0") in ("1", "true", "yes"),
            "client_id": query.get("client_id", ""),
        }
        return cls(**(values | overrides))

    @property
    def address(self) -> str:
        """``mqtt://USER@HOST:PORT/PREFIX``, never with the password (for messages)."""
        user = f"{self.username}@" if self.username else ""
        return f"{'mqtts' if self.tls else 'mqtt'}://{user}{self.host}:{self.port}/{self.prefix}"

    def tls_context(self) -> ssl.SSLContext | None:
        if not self.tls:
            return None
        try:
            context = ssl.create_default_context(cafile=self.ca_file)
            if self.cert_file is not None:
                context.load_cert_chain(self.cert_file, self.key_file)
        except (OSError, ssl.SSLError) as exc:
            raise ConfigError(f"{self.address}: TLS files: {exc}") from None
        if self.tls_insecure:
            context.check_hostname = False
        return context


def redact(url: str) -> str:
    """``url`` with any password replaced by ``***``."""
    parts = urlsplit(url)
    if parts.password is None:
        return url
    netloc = parts.netloc.replace(f":{parts.password}@", ":***@", 1)
    return parts._replace(netloc=netloc).geturl()
