"""What ``icsrl replay --plot`` draws of a replayed log, checked against the log (any format).

Imported by the replay tests (``tests/`` is on the path): :func:`check_replay_figure` draws a
:class:`~icsrl_mav.link.replay.ReplayResult` with :func:`icsrl_mav.plotting.draw_replay`, as the
command does, and asserts that the lines drawn are the log's: the speed and altitude panels the
flight's profile over time, the map the decisions' positions (or, without decisions, the track).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib.figure import Figure

from icsrl_mav.link.replay import TRACK_EVERY_S, ReplayResult
from icsrl_mav.pipeline import expert_names
from icsrl_mav.plotting import draw_replay, exposed_spans, flight_from_records
from icsrl_mav.scenario import ScenarioConfig


def _line(ax: Any, label: str) -> Any:
    lines = [line for line in ax.get_lines() if line.get_label() == label]
    assert len(lines) == 1, [line.get_label() for line in ax.get_lines()]
    return lines[0]


def _legend_texts(ax: Any) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()]


def check_replay_figure(result: ReplayResult, config: ScenarioConfig) -> dict[str, Any]:
    """Draw ``result`` and check every panel against it; what was drawn, for the caller's own checks:
    ``axes`` (map, speed, altitude), ``spans`` (the exposed time spans shaded, log time)."""
    fig = Figure(figsize=(6.4, 10.4), layout="constrained")
    axes = draw_replay(fig, result, config, title="replay")
    ax_map, ax_speed, ax_altitude = axes
    assert fig.axes == list(axes)
    flight = result.flight
    profile = np.array(flight.profile)
    assert flight.first_t_s is not None and len(profile) == len(flight.track) > 10, len(profile)
    t0 = flight.first_t_s

    # speed and altitude against time: the flight's own samples, and they span the flight
    speed, altitude = _line(ax_speed, "ground speed"), _line(ax_altitude, "altitude above home")
    np.testing.assert_array_equal(speed.get_xdata(), profile[:, 0] - t0)
    np.testing.assert_array_equal(speed.get_ydata(), profile[:, 1])
    np.testing.assert_array_equal(altitude.get_xdata(), profile[:, 0] - t0)
    np.testing.assert_array_equal(altitude.get_ydata(), profile[:, 2])
    assert profile[0, 0] == t0 and profile[-1, 0] > flight.last_t_s - 2 * TRACK_EVERY_S, (profile[-1, 0], flight)
    # sampled every TRACK_EVERY_S: the peaks the replay reports, all but what falls between samples
    assert 0.9 * flight.max_speed_m_s <= profile[:, 1].max() <= flight.max_speed_m_s, flight.max_speed_m_s
    assert 0.95 * flight.max_altitude_m <= profile[:, 2].max() <= flight.max_altitude_m, flight.max_altitude_m
    assert ax_speed.get_ylim()[0] == 0.0 and ax_speed.get_ylim()[1] > profile[:, 1].max()
    assert ax_altitude.get_ylim()[1] > profile[:, 2].max()

    spans: list[tuple[float, float]] = []
    if result.records:
        t_s = np.array([r.t_s for r in result.records])
        trajectory, experts, exposed = flight_from_records(result.records, config, 0, result.waypoints)
        friendly = _line(ax_map, "friendly track")
        np.testing.assert_array_equal(friendly.get_xdata(), trajectory.friendly[:, 1])  # east, area frame
        np.testing.assert_array_equal(friendly.get_ydata(), trajectory.friendly[:, 0])
        assert ax_map.get_title().startswith(f"replay: {result.outcome}"), ax_map.get_title()
        names = expert_names(result.records)
        if names is not None:  # the map's legend names every expert that was in control
            used = {f"{names[e]} in control" for e in np.unique(experts[experts >= 0])}
            assert used <= set(_legend_texts(ax_map)), _legend_texts(ax_map)
        # the first and last decision marked on both panels; exposed runs shaded, in log time
        for ax in (ax_speed, ax_altitude):
            marks = [line.get_xdata()[0] for line in ax.get_lines() if line.get_linestyle() == "--"]
            assert marks == [t_s[0] - t0, t_s[-1] - t0], marks
        spans = exposed_spans(t_s, exposed, config.dt_s)
        shaded = [(p.get_x() + t0, p.get_x() + p.get_width() + t0) for p in ax_speed.patches]
        np.testing.assert_allclose(np.reshape(shaded, (-1, 2)), np.reshape(spans, (-1, 2)), atol=1e-9)
        assert len(ax_altitude.patches) == len(spans)
        if spans:
            assert "exposed (inside a detection radius)" in _legend_texts(ax_speed)
    else:
        track = np.array(flight.track)
        vehicle = _line(ax_map, "vehicle")
        np.testing.assert_array_equal(vehicle.get_xdata(), track[:, 2])  # east, local frame
        np.testing.assert_array_equal(vehicle.get_ydata(), track[:, 1])
        assert not ax_speed.patches and not ax_altitude.patches  # no decisions, no exposures
    return {"axes": axes, "spans": spans}
