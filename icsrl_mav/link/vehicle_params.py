"""Vehicle parameters set for one flight and put back after it (``icsrl fly --set-params``).

:func:`applied_params` sets them on entry, each with the type and encoding the vehicle reports
it in (:meth:`~icsrl_mav.link.session.Session.set_param`, :mod:`icsrl_mav.link.params`), and
restores the old values on exit, also after an error or a signal that ended the mission.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager

from icsrl_mav.errors import ConfigError, LinkError
from icsrl_mav.link.params import REAL32, type_name
from icsrl_mav.link.session import Session

Say = Callable[[str], None]


@contextmanager
def applied_params(session: Session, wanted: Mapping[str, float], *, say: Say, warn: Say) -> Iterator[dict[str, float]]:
    """``wanted`` set on the vehicle while the block runs (:func:`set_params`); the old values of
    those set (yielded) restored after it (:func:`restore_params`). ``say`` gets each change,
    ``warn`` a value that could not be restored."""
    old = set_params(session, wanted, say=say, warn=warn)
    try:
        yield old
    finally:
        restore_params(session, old, say=say, warn=warn)


def set_params(session: Session, wanted: Mapping[str, float], *, say: Say, warn: Say) -> dict[str, float]:
    """Set ``wanted`` on the vehicle; returns the old values of those set (to restore). Raises
    :class:`ConfigError` for a parameter the vehicle does not have or a value its type cannot
    hold, after restoring those already set."""
    old: dict[str, float] = {}
    for name, value in wanted.items():
        before = session.param(name)
        if before is None:
            restore_params(session, old, say=say, warn=warn)
            raise ConfigError(f"--set-params {name}: the vehicle has no parameter {name} (or did not answer)")
        try:
            now = session.set_param(name, value)
        except ConfigError as exc:
            restore_params(session, old, say=say, warn=warn)
            raise ConfigError(f"--set-params {exc}") from None
        if now is None:
            restore_params(session, old, say=say, warn=warn)
            raise ConfigError(f"--set-params {name}={value:g}: the vehicle did not confirm the new value")
        old[name] = before
        clipped = "" if now == value else f" (the vehicle took {now:g})"
        param_type = session.param_types.get(name, REAL32)
        kind = "" if param_type == REAL32 else f" ({type_name(param_type)})"
        say(f"set {name} = {value:g}{kind}{clipped}, was {before:g}")
    return old


def restore_params(session: Session, old: Mapping[str, float], *, say: Say, warn: Say) -> None:
    """Put back the values :func:`set_params` replaced; a lost link is said (``warn``), not raised:
    it must not hide the mission's outcome or the other parameters."""
    for name, value in old.items():
        try:
            now = session.set_param(name, value)
        except (LinkError, OSError) as exc:
            now, why = None, f": {exc}"
        else:
            why = ""
        if now is None:
            warn(f"could not restore {name} = {value:g}{why}")
        else:
            say(f"restored {name} = {now:g}")
