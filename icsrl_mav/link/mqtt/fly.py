"""icsrl fly's MQTT side: what ``--threats mqtt://...`` and ``--publish mqtt://...`` open
(:func:`open_mqtt`), held as a :class:`FlyMqtt` for the mission and its summary.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from icsrl_mav.link.mqtt.config import MqttConfig
from icsrl_mav.link.mqtt.feed import MqttThreats
from icsrl_mav.link.mqtt.publish import MqttPublisher


def is_mqtt_url(text: str | None) -> bool:
    return text is not None and text.startswith(("mqtt://", "mqtts://"))


@dataclass
class FlyMqtt:
    """What ``icsrl fly --threats mqtt://... --publish mqtt://...`` opened (either may be None)."""

    feed: MqttThreats | None = None
    publisher: MqttPublisher | None = None

    @property
    def active(self) -> bool:
        return self.feed is not None or self.publisher is not None

    def summary(self) -> dict[str, Any]:
        """For the mission summary (``--json``): the feed's counts, each link's connects and drops."""
        out: dict[str, Any] = {}
        if self.feed is not None and self.feed.link is not None:
            link = self.feed.link
            out["threats"] = {
                "broker": link.config.address,
                "connects": link.connects,
                "dropped": link.dropped_incoming,
                **self.feed.stats.summary(),
            }
        if self.publisher is not None:
            link = self.publisher.link
            out["publish"] = {
                "broker": link.config.address,
                "connects": link.connects,
                "published": self.publisher.published,
                "dropped": link.dropped_outgoing,
            }
        return out

    def close(self) -> None:
        for part in (self.feed, self.publisher):
            if part is not None:
                part.close()


def open_mqtt(threats: str | None, publish: str | None, wait_s: float = 10.0) -> FlyMqtt:
    """Connect what ``--threats`` (when an MQTT URL) and ``--publish`` name; ConfigError or LinkError."""
    threats_config = MqttConfig.from_url(threats) if is_mqtt_url(threats) else None
    publish_config = MqttConfig.from_url(publish) if publish is not None else None
    out = FlyMqtt()
    try:
        if threats_config is not None:
            out.feed = MqttThreats.open(threats_config, wait_s)
        if publish_config is not None:
            out.publisher = MqttPublisher.open(publish_config, "fly", wait_s)
    except BaseException:
        out.close()
        raise
    return out
