"""MQTT: hostile tracks in, decisions and vehicle state out, over a broker (the edge).

:mod:`~icsrl_mav.link.mqtt.schema` is the track message (pure); :mod:`~icsrl_mav.link.mqtt.client`
holds the rest, whose names are re-exported here. See docs/mqtt.md.
"""

from __future__ import annotations

from icsrl_mav.link.mqtt.client import (
    AUTH_REFUSED_CODES,
    CLOCK_TOLERANCE_S,
    COMMANDS,
    FLUSH_BATCH,
    LOGGER,
    MAX_MESSAGES_PER_TICK,
    MAX_PARSE_S_PER_TICK,
    PARSE_BATCH,
    PASSWORD_ENV,
    PRIORITY_INBOX_SIZE,
    QOS_STATUS,
    QOS_STREAM,
    VEHICLE_PERIOD_S,
    AdsbRelay,
    FlyMqtt,
    MqttConfig,
    MqttLink,
    MqttPublisher,
    MqttThreats,
    is_mqtt_url,
    open_mqtt,
    redact,
    status_payload,
    vehicle_state,
)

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
