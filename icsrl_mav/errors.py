"""The project's one errors module: a base error and a few meaningful subclasses."""

from __future__ import annotations


class IcsrlError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(IcsrlError, ValueError):
    """A configuration value is invalid; the message names the field and the value."""


class CheckpointError(IcsrlError):
    """A checkpoint is missing, corrupt, or does not match what the caller expects."""


class LinkError(IcsrlError):
    """A MAVLink/MQTT link could not be opened, or a peer sent something unusable."""


class TrackingError(IcsrlError, ValueError):
    """A measurement was rejected by the tracker (the message says why)."""


class InputError(IcsrlError, ValueError):
    """Runtime input was rejected (malformed telemetry, NaN, a wrong shape): the caller keeps
    running; the message says what was wrong and where."""


class SolverError(IcsrlError):
    """A numerical solver (a planner's LP, an optimiser) failed on a well-formed problem."""


class ClusterError(IcsrlError):
    """A Ray cluster could not be reached, or a task failed there beyond its retries."""


class LinkUnavailable(LinkError):
    """A link the command line names could not be opened (the vehicle's, a broker's): exit 3."""


class LinkLost(LinkError):
    """The link to the vehicle failed during a mission: exit 3 (``cli.EXIT_CODES``)."""


class MissionNotFlown(IcsrlError):
    """The vehicle refused what the mission needs (arming, a mode): exit 1."""


EXIT_SUCCESS, EXIT_MISSION_FAILED, EXIT_BAD_ARGS, EXIT_LINK_LOST = 0, 1, 2, 3
"""The exit codes of ``icsrl`` commands (``cli.EXIT_CODES`` maps the errors onto them)."""
