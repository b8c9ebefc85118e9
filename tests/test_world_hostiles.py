"""The hostile kernel: patrol loops, detection, pursuit with lead, search, give-up, steering limits.

Most tests drive :class:`icsrl_mav.world.hostiles.Hostiles` directly on a hand-made situation
and compare every step with a float64 reference of the rules in its docstring; two run the
whole :class:`World` (detection onset through ``step_external``, and the speed and turn-rate
limits over random episodes).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from icsrl_mav.scenario import ScenarioConfig, get_scenario
from icsrl_mav.world import INTERCEPT, PATROL, SEARCH, World, dead_reckoned_aim, lead_pursuit_aim, wrap_angle
from icsrl_mav.world.hostiles import N_LOOP_CORNERS, Hostiles
from icsrl_mav.world.spawn import draw_spawn

STATIC = get_scenario("static")
SQUARE = np.array([[5_000.0, 5_000.0], [5_000.0, 6_000.0], [6_000.0, 6_000.0], [6_000.0, 5_000.0]])
"""A 1 km patrol square, flown clockwise seen from above (north, then east, then ...)."""
NOWHERE = np.array([[100.0, 100.0]])  # a friendly position far from SQUARE (> 6 km)
HEADING_ATOL_RAD = 1e-4  # float32 kernel against a float64 reference
POSITION_ATOL_M = 0.05


# ----------------------------------------------------------------------------------------
# lead_pursuit_aim / dead_reckoned_aim
# ----------------------------------------------------------------------------------------
def test_lead_is_distance_over_hostile_speed_capped_at_lead_max() -> None:
    friendly, vel = np.array([1_000.0, 2_000.0]), np.array([0.0, 25.0])
    # 150 m at 15 m/s: 10 s ahead; 600 m: 40 s, capped at 20 s.
    np.testing.assert_allclose(lead_pursuit_aim(friendly, vel, np.array(150.0), 15.0, 20.0), [1_000.0, 2_250.0])
    np.testing.assert_allclose(lead_pursuit_aim(friendly, vel, np.array(600.0), 15.0, 20.0), [1_000.0, 2_500.0])
    np.testing.assert_array_equal(lead_pursuit_aim(friendly, vel, np.array(600.0), 15.0, 0.0), friendly)


def test_lead_pursuit_broadcasts_and_keeps_the_input_dtype() -> None:
    rng = np.random.default_rng(0)
    friendly = rng.uniform(0, 1e4, (3, 1, 2))
    vel = rng.uniform(-25, 25, (4, 2))
    dist = rng.uniform(0, 2e3, (3, 4))
    aim = lead_pursuit_aim(friendly, vel, dist, 15.0, 20.0)
    assert aim.shape == (3, 4, 2) and aim.dtype == np.float64
    for i in range(3):
        for j in range(4):
            lead = min(dist[i, j] / 15.0, 20.0)
            np.testing.assert_allclose(aim[i, j], friendly[i, 0] + vel[j] * lead, rtol=1e-12)
    f32 = lead_pursuit_aim(friendly.astype(np.float32), vel.astype(np.float32), dist.astype(np.float32), 15.0, 20.0)
    assert f32.dtype == np.float32
    np.testing.assert_allclose(f32, aim, rtol=1e-5)


def test_dead_reckoning_stops_at_the_horizon() -> None:
    seen, vel = np.array([[0.0, 0.0]]), np.array([[10.0, -5.0]])
    np.testing.assert_allclose(dead_reckoned_aim(seen, vel, np.array([3.0]), 20.0), [[30.0, -15.0]])
    np.testing.assert_allclose(dead_reckoned_aim(seen, vel, np.array([30.0]), 20.0), [[200.0, -100.0]])


# ----------------------------------------------------------------------------------------
# the kernel on hand-made situations
# ----------------------------------------------------------------------------------------
def square_patroller(config: ScenarioConfig, pos: tuple[float, float], heading_rad: float) -> Hostiles:
    """One hostile in one world on the SQUARE loop, heading for corner 0."""
    hostiles = Hostiles(config.replace(n_hostiles=1), 1)
    direction = np.array([[[math.cos(heading_rad), math.sin(heading_rad)]]])
    hostiles.spawn(np.array([0]), SQUARE[None, None], np.array([[0]]), np.array([[pos]]), direction)
    return hostiles


def state(h: Hostiles) -> tuple[np.ndarray, float]:
    """Position ``(2,)`` and heading of the (single) hostile, float64."""
    return np.array([h.north_m[0, 0], h.east_m[0, 0]], float), math.atan2(h.dir_east[0, 0], h.dir_north[0, 0])


def steered(heading_rad: float, pos: np.ndarray, aim: np.ndarray, max_turn_rad: float) -> float:
    """Reference steering: turn towards the aim by at most ``max_turn_rad``."""
    error = wrap_angle(math.atan2(aim[1] - pos[1], aim[0] - pos[0]) - heading_rad)
    return float(wrap_angle(heading_rad + np.clip(error, -max_turn_rad, max_turn_rad)))


def test_patrol_reaches_its_corners_in_order_and_loops() -> None:
    c = STATIC
    hostiles = square_patroller(c, (5_500.0, 5_000.0), math.pi)  # on the leg 3 -> 0, heading south
    reached = []
    for _ in range(700):  # 4 km loop at 15 m/s: about 270 s per lap
        before = int(hostiles.waypoint_index[0, 0])
        hostiles.advance(NOWHERE, np.array([25.0]), np.array([0.0]), c.dt_s)
        assert hostiles.mode[0, 0] == PATROL
        after = int(hostiles.waypoint_index[0, 0])
        if after != before:
            pos, _ = state(hostiles)
            gap = np.linalg.norm(pos - SQUARE[before])
            assert gap < c.waypoint_radius_m, f"switched from corner {before} {gap:.0f} m away"
            reached.append(before)
    assert reached[:9] == [0, 1, 2, 3, 0, 1, 2, 3, 0], f"corners reached in order {reached}"


def test_spawned_patrols_cycle_their_corners_in_order() -> None:
    c = STATIC
    rng = np.random.default_rng(5)
    n = 16
    spawn = draw_spawn(c, rng, n)
    hostiles = Hostiles(c, n)
    hostiles.spawn(np.arange(n), spawn.waypoints_m, spawn.waypoint_index, spawn.hostile_pos_m, spawn.hostile_dir)
    far = np.zeros((n, 2))  # the area's south-west corner: > 4 km from every patrol loop
    switches = np.zeros((c.n_hostiles, n), int)
    for _ in range(600):
        before = hostiles.waypoint_index.copy()
        hostiles.advance(far, np.full(n, 25.0), np.zeros(n), c.dt_s)
        assert (hostiles.mode == PATROL).all()
        step = (hostiles.waypoint_index - before) % N_LOOP_CORNERS
        assert np.isin(step, (0, 1)).all(), "a hostile skipped a corner"
        switches += step
    assert switches.min() >= N_LOOP_CORNERS, f"some hostile did not complete a loop: {switches.min()} corners"


def test_intercept_with_lead_then_search_for_give_up_s_then_patrol() -> None:
    """Every step against a reference: seen -> lead pursuit; lost -> dead-reckoned last sighting
    for give_up_s; then the patrol corner again. Speed constant, turns limited throughout."""
    c = STATIC
    hostiles = square_patroller(c, (5_500.0, 5_000.0), math.pi)
    friendly0, vel = np.array([5_000.0, 6_200.0]), np.array([0.0, 25.0])  # 1.3 km away, flying east
    max_turn = c.hostile_w_max_rad_s * c.dt_s
    seen_steps, modes = 8, []
    last_seen, lost_s = None, 0.0
    for t in range(seen_steps + 60):
        pos, heading = state(hostiles)
        friendly = friendly0 + vel * t if t < seen_steps else NOWHERE[0]
        distance = float(np.linalg.norm(friendly - pos))
        if distance < c.detect_radius_m:
            expected_mode, lost_s = INTERCEPT, 0.0
            aim = lead_pursuit_aim(friendly, vel, np.array(distance), c.hostile_speed_m_s, c.intercept_lead_max_s)
            last_seen = friendly.copy()
        elif last_seen is not None and lost_s + c.dt_s <= c.give_up_s:
            expected_mode, lost_s = SEARCH, lost_s + c.dt_s
            aim = dead_reckoned_aim(last_seen, vel, np.array(lost_s), c.intercept_lead_max_s)
        else:
            expected_mode, last_seen, aim = PATROL, None, SQUARE[int(hostiles.waypoint_index[0, 0])]
        hostiles.advance(friendly[None], np.array([25.0]), np.array([math.pi / 2]), c.dt_s)
        new_pos, new_heading = state(hostiles)
        assert hostiles.mode[0, 0] == expected_mode, f"step {t}: mode {hostiles.mode[0, 0]}, want {expected_mode}"
        want = steered(heading, pos, aim, max_turn)
        assert abs(wrap_angle(new_heading - want)) < HEADING_ATOL_RAD, f"step {t}: heading {new_heading}, want {want}"
        step = c.hostile_speed_m_s * c.dt_s * np.array([math.cos(new_heading), math.sin(new_heading)])
        np.testing.assert_allclose(new_pos, pos + step, atol=POSITION_ATOL_M)
        modes.append(int(hostiles.mode[0, 0]))
    assert modes[:seen_steps] == [INTERCEPT] * seen_steps
    n_search = round(c.give_up_s / c.dt_s)
    assert modes[seen_steps : seen_steps + n_search] == [SEARCH] * n_search
    assert set(modes[seen_steps + n_search :]) == {PATROL}


def test_lead_changes_the_aim_from_pure_pursuit() -> None:
    """The situation above is not one where lead and pure pursuit agree (else it proves nothing)."""
    c = STATIC
    hostiles = square_patroller(c, (5_500.0, 5_000.0), math.atan2(1_200.0, -500.0) + 0.1)
    friendly, vel = np.array([5_000.0, 6_200.0]), np.array([0.0, 25.0])
    pos, _ = state(hostiles)
    distance = np.array(np.linalg.norm(friendly - pos))
    lead = lead_pursuit_aim(friendly, vel, distance, c.hostile_speed_m_s, c.intercept_lead_max_s)
    hostiles.advance(friendly[None], np.array([25.0]), np.array([math.pi / 2]), c.dt_s)
    _, new_heading = state(hostiles)
    to_lead = math.atan2(lead[1] - pos[1], lead[0] - pos[0])
    to_friendly = math.atan2(friendly[1] - pos[1], friendly[0] - pos[0])
    assert abs(wrap_angle(new_heading - to_lead)) < HEADING_ATOL_RAD  # within one turn: exactly at the aim
    assert abs(wrap_angle(to_lead - to_friendly)) > 0.05  # here about 0.11 rad, 1000x the tolerance


# ----------------------------------------------------------------------------------------
# the kernel inside the World
# ----------------------------------------------------------------------------------------
def test_intercept_starts_exactly_when_the_friendly_enters_the_detection_radius() -> None:
    c = STATIC.replace(pos_noise_m=0.0, vel_noise_m_s=0.0)
    world = World(c, 1, seed=0)
    hostiles = np.full((1, c.n_hostiles, 2), 9_500.0)
    hostiles[0, 0] = [5_000.0, 5_000.0]
    world.set_hostiles(hostiles, np.full((1, c.n_hostiles), math.pi / 2))
    friendly = np.array([3_300.0, 5_000.0])  # 1.7 km south, closing at 25 m/s (and 15 m/s hostile drift)
    inside_before = []
    for _ in range(20):
        friendly = friendly + np.array([25.0, 0.0])
        # The kernel decides on the friendly's new position and the hostile's position before its move.
        distance = float(np.linalg.norm(friendly - world.h_pos[0, 0]))
        assert abs(distance - c.detect_radius_m) > 0.01, "ambiguous test geometry"
        world.step_external(friendly[None], np.array([25.0]), np.array([0.0]), c.dt_s)
        inside = distance < c.detect_radius_m
        assert (world.h_mode[0, 0] == INTERCEPT) == inside, f"at {distance:.2f} m: mode {world.h_mode[0, 0]}"
        inside_before.append(inside)
    assert inside_before[0] is False and inside_before[-1] is True


@pytest.mark.parametrize("substeps", [1, 3])
def test_hostiles_fly_at_constant_speed_and_never_turn_faster_than_w_max(substeps: int) -> None:
    c = STATIC.replace(substeps=substeps)
    n = 32
    world = World(c, n, seed=3)
    rng = np.random.default_rng(3)
    limits = np.array([c.a_max_m_s2, c.w_max_rad_s])
    max_turn, turns, modes = c.hostile_w_max_rad_s * c.dt_s, [], set()
    for _ in range(400):
        pos, heading = world.h_pos, world.h_heading
        world.step(rng.uniform(-1.0, 1.0, (n, 2)) * limits)
        turn = np.abs(wrap_angle(world.h_heading - heading))
        assert turn.max() <= max_turn * (1 + 1e-5) + 1e-6, f"turned {turn.max():.6f} rad > {max_turn} in one step"
        flown = np.linalg.norm(world.h_pos - pos, axis=-1)
        if substeps == 1:  # a straight step: exactly v dt (with sub-steps the chord is slightly shorter)
            np.testing.assert_allclose(flown, c.hostile_speed_m_s * c.dt_s, atol=5e-3)
        else:
            assert (flown <= c.hostile_speed_m_s * c.dt_s + 5e-3).all()
            assert (flown >= c.hostile_speed_m_s * c.dt_s * math.cos(max_turn / 2) - 5e-3).all()
        turns.append(turn.max())
        modes.update(world.h_mode.ravel().tolist())
        world.reset(world.done)
    assert max(turns) > 0.99 * max_turn, "no hostile ever turned at its limit: the test proves nothing"
    assert {PATROL, INTERCEPT, SEARCH} <= modes
