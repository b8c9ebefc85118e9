"""The scale K a mission flies at when ``--scale`` is not given (``--threats sim:SEED``).

A real copter is slower than the scenario: K is its horizontal speed limit over the scenario's
``v_max`` (at most 1), read from the parameter it reports (:func:`scale_from_params`, before
the take-off), or, when it reports none, measured on a full-speed leg towards the target after
the take-off (:func:`measured_scale`). K is kept to 3 significant digits: it is printed, logged in
the tlog header and replayed exactly.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections.abc import Callable

from icsrl_mav.errors import LinkError
from icsrl_mav.link.autopilot import vehicle_top_speed
from icsrl_mav.link.session import Session
from icsrl_mav.link.setpoint import velocity_target
from icsrl_mav.referee import Referee
from icsrl_mav.runtime.options import MissionOptions

MEASURE_LEG_S = 10.0
"""Vehicle seconds of the full-speed leg that measures a vehicle's top speed."""
MEASURE_STEADY_S = 2.0
"""The top speed is the median ground speed over the leg's last this many seconds."""


def scale_from_params(session: Session, options: MissionOptions, say: Callable[[str], None]) -> MissionOptions:
    """``options`` at the scale the vehicle's speed-limit parameter allows, or marked to measure it
    after the take-off (``measure_scale``) when it reports none."""
    config = options.scenario
    top = vehicle_top_speed(session)
    if top is None:
        say("fly: no speed limit reported: the scale will be measured after the take-off")
        return dataclasses.replace(options, measure_scale=True)
    scale = float(f"{min(1.0, top[1] / config.v_max_m_s):.3g}")
    say(f"fly: scale K = {scale:.3g} ({top[0]} = {top[1]:g} m/s, v_max {config.v_max_m_s:g} m/s)")
    return dataclasses.replace(options, scale=scale)


def measure_top_speed(
    session: Session, speed_m_s: float, bearing_rad: float, tick_s: float, leg_s: float = MEASURE_LEG_S
) -> tuple[float, int]:
    """Stream a ``speed_m_s`` velocity setpoint along ``bearing_rad`` for ``leg_s`` of vehicle time;
    returns (the median ground speed over the last :data:`MEASURE_STEADY_S`, setpoints sent)."""
    tel = session.telemetry
    vn, ve = speed_m_s * math.cos(bearing_rad), speed_m_s * math.sin(bearing_rad)
    start, samples, sent = tel.t_s, [], 0
    while tel.t_s - start < leg_s:
        target = session.target
        session.send(velocity_target(vn, ve, 0.0, 0.0, target_system=target[0], target_component=target[1]))
        sent += 1
        session.advance(tick_s)
        own = tel.own
        if own is not None and tel.t_s - start >= leg_s - MEASURE_STEADY_S:
            samples.append(own.speed_m_s)
    if not samples:
        raise LinkError(f"no own state during the {leg_s:.0f} s speed-measuring leg")
    return statistics.median(samples), sent


def measured_scale(
    session: Session, options: MissionOptions, tick_s: float, say: Callable[[str], None]
) -> tuple[MissionOptions, int]:
    """Fly a leg towards the target at the scenario's ``v_max``; ``options`` at the scale K from the
    speed reached, and the setpoints the leg sent."""
    c = options.scenario
    assert options.threats_seed is not None
    tn, te = Referee(c, options.threats_seed).target_ne_m  # its bearing is the same at every scale
    top, sent = measure_top_speed(session, c.v_max_m_s, math.atan2(te, tn), tick_s)
    scale = float(f"{min(1.0, top / c.v_max_m_s):.3g}")
    say(
        f"fly: scale K = {scale:.3g} (measured: {top:.2f} m/s over the last {MEASURE_STEADY_S:g} s of a "
        f"{MEASURE_LEG_S:g} s leg at {c.v_max_m_s:g} m/s; v_max {c.v_max_m_s:g} m/s)"
    )
    return dataclasses.replace(options, scale=scale), sent
