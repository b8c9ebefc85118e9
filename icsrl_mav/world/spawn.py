"""Episode spawn: where the friendly starts, where the defended zone is, where the hostiles patrol.

One call of :func:`draw_spawn` draws ``M`` new episodes from the world's generator, in a fixed
order (so a seed gives the same episodes):

1. the defended-zone centre (which is also the initial target), uniform in the scenario's
   ``defended_north_m`` x ``defended_east_m`` box;
2. the friendly's start, uniform in the ``start_north_m`` x ``start_east_m`` box south of it,
   heading at the target give or take ``start_heading_spread_rad``;
3. one patrol loop per hostile (:func:`draw_patrol_loops`): the K hostiles share a ring around
   the centre in K equal sectors (the whole pattern randomly rotated, each sector jittered),
   each loop a quadrilateral spanning ``+-patrol_arc_rad`` along the ring and
   ``+-patrol_depth_m`` across it, flown clockwise or anticlockwise at random;
4. each hostile's start (:func:`place_on_loops`): a random point on a random leg of its loop,
   heading along that leg.

Everything here is float64 and world-major ``(M, ...)``; the world facade writes it into its
own arrays (and the hostile kernel's float32 ones).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icsrl_mav.scenario import ScenarioConfig
from icsrl_mav.world.hostiles import N_LOOP_CORNERS
from icsrl_mav.world.kinematics import TWO_PI, row_norm, wrap_angle

PATROL_SECTOR_JITTER_RAD = 0.15
"""Ours: each hostile's sector centre is moved by up to +-this from the even K-way split of the
ring, so the hostiles are not a perfectly regular (and so predictable) pattern."""

LOOP_CORNER_DEPTH = (-1.0, -1.0, 1.0, 1.0)
"""Ours: corner c of a patrol loop lies ``LOOP_CORNER_DEPTH[c] * patrol_depth_m`` off the ring
radially (inner, inner, outer, outer) ..."""
LOOP_CORNER_ARC = (-1.0, 1.0, 1.0, -1.0)
"""... and ``LOOP_CORNER_ARC[c] * patrol_arc_rad`` along it: corners in this order trace the
inner leg, a radial leg out, the outer leg back and a radial leg in (N_LOOP_CORNERS entries)."""

REVERSE_LOOP_PROBABILITY = 0.5
"""Ours: chance that a loop's corners are flown in the reverse order, so that half the hostiles
circle each way round their sector."""

WAYPOINT_AREA_MARGIN_M = 200.0
"""Ours: loop corners are clipped to at least this far inside the area's edges, so that a hostile
rounding a corner stays inside the area."""

LEG_LENGTH_FLOOR_M = 1e-9
"""Ours: a start leg is normalised by ``max(length, this)``: a degenerate leg (two corners clipped
onto the same point) gives a zero heading vector instead of a NaN."""


_CORNER_DEPTH = np.array(LOOP_CORNER_DEPTH)
_CORNER_ARC = np.array(LOOP_CORNER_ARC)


@dataclass(frozen=True)
class EpisodeSpawn:
    """``M`` freshly drawn episodes, world-major, float64 (``waypoint_index`` int64)."""

    centre_m: np.ndarray
    """``(M, 2)`` defended-zone centre and initial target [north_m, east_m]."""
    start_m: np.ndarray
    """``(M, 2)`` friendly start position."""
    start_heading_rad: np.ndarray
    """``(M,)`` friendly start heading, wrapped to [-pi, pi)."""
    waypoints_m: np.ndarray
    """``(M, K, N_LOOP_CORNERS, 2)`` patrol loop corners, in flying order."""
    waypoint_index: np.ndarray
    """``(M, K)`` the corner each hostile is heading for."""
    hostile_pos_m: np.ndarray
    """``(M, K, 2)`` hostile start positions, on the leg ending at ``waypoint_index``."""
    hostile_dir: np.ndarray
    """``(M, K, 2)`` hostile start unit heading vectors [north, east], along that leg."""


def draw_spawn(config: ScenarioConfig, rng: np.random.Generator, m: int) -> EpisodeSpawn:
    """Draw ``m`` new episodes (the order of the draws is part of the seeded behaviour)."""
    c = config
    centre, start = np.empty((m, 2)), np.empty((m, 2))  # [north, east] columns, drawn in this order
    centre[:, 0] = rng.uniform(*c.defended_north_m, m)
    centre[:, 1] = rng.uniform(*c.defended_east_m, m)
    start[:, 0] = rng.uniform(*c.start_north_m, m)
    start[:, 1] = rng.uniform(*c.start_east_m, m)
    to_target = centre - start
    bearing = np.arctan2(to_target[:, 1], to_target[:, 0])
    heading = wrap_angle(bearing + rng.uniform(-1, 1, m) * c.start_heading_spread_rad)
    waypoints = draw_patrol_loops(c, rng, centre)
    wp_idx, h_pos, h_dir = place_on_loops(rng, waypoints)
    return EpisodeSpawn(centre, start, heading, waypoints, wp_idx, h_pos, h_dir)


def draw_patrol_loops(config: ScenarioConfig, rng: np.random.Generator, centre_m: np.ndarray) -> np.ndarray:
    """One loop per hostile around each centre ``(M, 2)``: corners ``(M, K, N_LOOP_CORNERS, 2)``."""
    c, m, k = config, centre_m.shape[0], config.n_hostiles
    sector = TWO_PI * np.arange(k) / k
    theta = (
        rng.uniform(0, TWO_PI, (m, 1))
        + sector
        + rng.uniform(-PATROL_SECTOR_JITTER_RAD, PATROL_SECTOR_JITTER_RAD, (m, k))
    )
    radius = rng.uniform(*c.patrol_ring_m, (m, k))
    corner_r = radius[..., None] + c.patrol_depth_m * _CORNER_DEPTH
    corner_a = theta[..., None] + c.patrol_arc_rad * _CORNER_ARC
    reverse = rng.random((m, k)) < REVERSE_LOOP_PROBABILITY
    corner_a = np.where(reverse[..., None], corner_a[..., ::-1], corner_a)
    corner_r = np.where(reverse[..., None], corner_r[..., ::-1], corner_r)
    wps = centre_m[:, None, None, :] + corner_r[..., None] * np.stack([np.cos(corner_a), np.sin(corner_a)], -1)
    return np.clip(wps, WAYPOINT_AREA_MARGIN_M, c.area_m - WAYPOINT_AREA_MARGIN_M)


def place_on_loops(rng: np.random.Generator, waypoints_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start each hostile at a uniform point of a uniformly chosen leg of its loop, flying along it.

    Returns the corner it heads for ``(M, K)``, its position ``(M, K, 2)`` and unit heading
    vector ``(M, K, 2)``.
    """
    m, k = waypoints_m.shape[:2]
    wp_idx = rng.integers(0, N_LOOP_CORNERS, (m, k))
    rows, cols = np.arange(m)[:, None], np.arange(k)
    prev_wp = waypoints_m[rows, cols, (wp_idx - 1) % N_LOOP_CORNERS]
    next_wp = waypoints_m[rows, cols, wp_idx]
    pos = prev_wp + rng.random((m, k, 1)) * (next_wp - prev_wp)
    leg = next_wp - pos
    leg /= np.maximum(row_norm(leg, keepdims=True), LEG_LENGTH_FLOOR_M)
    return wp_idx, pos, leg
