"""What a mission can be given besides the vehicle: a feed of hostiles and publishers of its decisions."""

from __future__ import annotations

from typing import Protocol

from icsrl_mav.link.session import Session
from icsrl_mav.pipeline import DecisionRecord, HostileMeasurement


class ThreatFeed(Protocol):
    """Hostiles from outside the MAVLink link (``--threats mqtt://``, :class:`~icsrl_mav.link.mqtt.MqttThreats`)."""

    def report(self, session: Session) -> list[str]:
        """Take what arrived (once per loop tick); the texts to say."""
        ...

    def hostiles_at(self, t_s: float) -> list[HostileMeasurement]:
        """The latest reports, local NED, on the vehicle clock, for a decision at ``t_s``."""
        ...

    @property
    def stop_reason(self) -> str | None:
        """Set when the feed's operator asked to end the mission (it ends as on SIGTERM)."""
        ...


class MissionPublisher(Protocol):
    """Decisions and vehicle state also go here (``--publish mqtt://``, link.mqtt.MqttPublisher;
    ``--gcs``, link.gcs.GcsForwarder)."""

    def decision(self, record: DecisionRecord) -> None: ...

    def vehicle(self, session: Session) -> None: ...


class _FanOut:
    def __init__(self, publishers: list[MissionPublisher]) -> None:
        self.publishers = publishers

    def decision(self, record: DecisionRecord) -> None:
        for p in self.publishers:
            p.decision(record)

    def vehicle(self, session: Session) -> None:
        for p in self.publishers:
            p.vehicle(session)


def fan_out(*publishers: MissionPublisher | None) -> MissionPublisher | None:
    """One publisher for those given (None for none, the one itself for one)."""
    given = [p for p in publishers if p is not None]
    return None if not given else given[0] if len(given) == 1 else _FanOut(given)
