"""MQTT: hostile tracks in, decisions and vehicle state out, over a broker (the edge).

One module per role, each importing only those before it:

- :mod:`~icsrl_mav.link.mqtt.schema`: the track message, parsed to a typed report or a rejection
  with its reason, ordered by ``seq``/time, counted (pure: no sockets, no clock);
- :mod:`~icsrl_mav.link.mqtt.config`: :class:`MqttConfig` (one broker, from its ``mqtt://`` URL),
  :func:`redact`, the QoS levels;
- :mod:`~icsrl_mav.link.mqtt.client`: :class:`MqttLink`, the aiomqtt client in a background thread
  with thread-safe queues, reconnect with backoff, status and Last Will;
- :mod:`~icsrl_mav.link.mqtt.feed`: :class:`MqttThreats`, ``icsrl fly --threats mqtt://...``;
- :mod:`~icsrl_mav.link.mqtt.publish`: :class:`MqttPublisher` (``--publish mqtt://...`` and the
  publishing half of ``icsrl bridge``), :func:`vehicle_state`, :class:`AdsbRelay`;
- :mod:`~icsrl_mav.link.mqtt.fly`: :func:`open_mqtt`, what ``icsrl fly`` opens (:class:`FlyMqtt`).

The names below are re-exported from those modules. See docs/mqtt.md.
"""

from __future__ import annotations

from icsrl_mav.link.mqtt.client import (
    AUTH_REFUSED_CODES,
    FLUSH_BATCH,
    LOGGER,
    PRIORITY_INBOX_SIZE,
    MqttLink,
    status_payload,
)
from icsrl_mav.link.mqtt.config import PASSWORD_ENV, QOS_STATUS, QOS_STREAM, MqttConfig, redact
from icsrl_mav.link.mqtt.feed import (
    CLOCK_TOLERANCE_S,
    COMMANDS,
    MAX_MESSAGES_PER_TICK,
    MAX_PARSE_S_PER_TICK,
    PARSE_BATCH,
    MqttThreats,
)
from icsrl_mav.link.mqtt.fly import FlyMqtt, is_mqtt_url, open_mqtt
from icsrl_mav.link.mqtt.publish import VEHICLE_PERIOD_S, AdsbRelay, MqttPublisher, vehicle_state

__all__ = [
    "AUTH_REFUSED_CODES",
    "CLOCK_TOLERANCE_S",
    "COMMANDS",
    "FLUSH_BATCH",
    "LOGGER",
    "MAX_MESSAGES_PER_TICK",
    "MAX_PARSE_S_PER_TICK",
    "PARSE_BATCH",
    "PASSWORD_ENV",
    "PRIORITY_INBOX_SIZE",
    "QOS_STATUS",
    "QOS_STREAM",
    "VEHICLE_PERIOD_S",
    "AdsbRelay",
    "FlyMqtt",
    "MqttConfig",
    "MqttLink",
    "MqttPublisher",
    "MqttThreats",
    "is_mqtt_url",
    "open_mqtt",
    "redact",
    "status_payload",
    "vehicle_state",
]
