"""The autopilot's behaviour, driven message by message without sockets (deterministic, fast).

Each test feeds decoded pymavlink messages from a ground station (sysid 255, compid 190) into
a :class:`~sim_vehicle.vehicle.Vehicle`, advances vehicle time and reads what it sent.
"""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.link.lockstep import LOCKSTEP_STEP_CMD
from icsrl_mav.link.setpoint import (
    IGNORE_ACCELERATION,
    IGNORE_POSITION,
    IGNORE_VELOCITY,
    IGNORE_YAW,
    IGNORE_YAW_RATE,
    MASK_POSITION,
    MASK_VELOCITY,
)
from sim_vehicle.config import VehicleConfig
from sim_vehicle.params import SPECS
from sim_vehicle.telemetry import ICAO_BASE
from sim_vehicle.vehicle import BRAKE, DISARM_FORCE_MAGIC, GUIDED, LAND, RTL, STABILIZE, Vehicle

REAL32 = mav.MAV_PARAM_TYPE_REAL32
SIM_VEHICLE_DIR = Path(__file__).parents[1] / "sim_vehicle"


class Gcs:
    """A ground station talking to one in-process vehicle."""

    def __init__(self, config: VehicleConfig | None = None, guid_timeout_s: float = 30.0) -> None:
        self.v = Vehicle(config or VehicleConfig(), lockstep=True)
        self.enc = mav.MAVLink(None, 255, 190)
        self.sent: list[mav.MAVLink_message] = []
        # Setpoints here are sent once and then flown for a while; the timeout has its own tests.
        self.send(mav.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", guid_timeout_s, mav.MAV_PARAM_TYPE_REAL32))

    def send(self, msg: mav.MAVLink_message) -> list[mav.MAVLink_message]:
        """Deliver ``msg`` as the vehicle would receive it; returns what the vehicle answered."""
        self.v.handle(self.enc.decode(bytearray(msg.pack(self.enc))))
        return self.take()

    def take(self) -> list[mav.MAVLink_message]:
        out, self.v.outbox[:] = list(self.v.outbox), []
        self.sent.extend(out)
        return out

    def command(self, command: int, *params: float) -> mav.MAVLink_message:
        p = [*params, *[0.0] * (7 - len(params))]
        acks = [
            m
            for m in self.send(mav.MAVLink_command_long_message(1, 1, command, 0, *p))
            if m.get_type() == "COMMAND_ACK"
        ]
        assert len(acks) == 1, f"expected one COMMAND_ACK for command {command}, got {acks}"
        return acks[0]

    def fly(self, seconds: float) -> list[mav.MAVLink_message]:
        self.v.advance(seconds)
        return self.take()

    def texts(self) -> list[str]:
        return [m.text for m in self.sent if m.get_type() == "STATUSTEXT"]

    def local_target(self, mask: int, frame: int = mav.MAV_FRAME_LOCAL_NED, **f: float) -> None:
        vals = [f.get(k, 0.0) for k in ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate")]
        self.send(mav.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *vals))

    def airborne(self, alt_m: float = 20.0) -> None:
        self.fly(1.5)
        assert self.command(mav.MAV_CMD_DO_SET_MODE, 1, GUIDED).result == mav.MAV_RESULT_ACCEPTED
        assert self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED
        assert self.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m).result == mav.MAV_RESULT_ACCEPTED
        self.fly(alt_m / 5.0 + 5.0)
        assert abs(-self.v.state.down_m - alt_m) < 0.5, f"takeoff reached {-self.v.state.down_m:.2f} m"


def of_type(msgs: list[mav.MAVLink_message], name: str) -> list[mav.MAVLink_message]:
    return [m for m in msgs if m.get_type() == name]


def request(g: Gcs, msg_id: int) -> list[mav.MAVLink_message]:
    """REQUEST_MESSAGE ``msg_id`` once; what the vehicle answered (the message(s) and the ACK)."""
    return g.send(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0))


# --- identity, commands ------------------------------------------------------------------
def test_heartbeat_has_arducopter_identity_and_one_hertz_rate() -> None:
    g = Gcs()
    g.fly(0.5)
    hbs = of_type(g.fly(10.0), "HEARTBEAT")
    assert len(hbs) == 10, f"{len(hbs)} HEARTBEATs in 10 s of vehicle time (expected 10)"
    hb = hbs[-1]
    assert (hb.type, hb.autopilot) == (mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.custom_mode == STABILIZE and hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mav.MAV_STATE_STANDBY


def test_arming_before_prearm_checks_pass_is_refused_with_a_reason() -> None:
    g = Gcs()
    ack = g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mav.MAV_RESULT_FAILED, f"arming at t=0 answered {ack.result}"
    assert (ack.target_system, ack.target_component) == (255, 190), "ACK not addressed to the sender"
    assert any(t.startswith("PreArm") for t in g.texts()), f"no PreArm STATUSTEXT: {g.texts()}"
    g.fly(1.5)
    assert g.command(mav.MAV_CMD_DO_SET_MODE, 1, RTL).result == mav.MAV_RESULT_ACCEPTED
    assert g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_FAILED, "armed in RTL"
    assert any("not armable" in t for t in g.texts()), g.texts()


def test_commands_work_as_command_int_and_unknown_ones_are_unsupported() -> None:
    g = Gcs()
    acks = of_type(
        g.send(mav.MAVLink_command_int_message(1, 1, 0, mav.MAV_CMD_DO_SET_MODE, 0, 0, 1, GUIDED, 0, 0, 0, 0, 0)),
        "COMMAND_ACK",
    )
    assert acks[0].result == mav.MAV_RESULT_ACCEPTED and g.v.mode == GUIDED
    assert g.command(mav.MAV_CMD_DO_SET_MODE, 1, 99).result == mav.MAV_RESULT_FAILED, "unknown mode 99 accepted"
    assert g.command(mav.MAV_CMD_DO_DIGICAM_CONTROL).result == mav.MAV_RESULT_UNSUPPORTED
    assert g.command(LOCKSTEP_STEP_CMD).result == mav.MAV_RESULT_ACCEPTED  # the lockstep step itself


def test_set_mode_message_changes_mode_and_is_acknowledged_like_ardupilot() -> None:
    g = Gcs()
    acks = of_type(
        g.send(mav.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)), "COMMAND_ACK"
    )
    assert g.v.mode == GUIDED and acks and acks[0].command == mav.MAVLINK_MSG_ID_SET_MODE


def test_takeoff_needs_guided_and_armed() -> None:
    g = Gcs()
    g.fly(1.5)
    assert g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED  # STABILIZE
    assert g.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10).result == mav.MAV_RESULT_FAILED
    g.command(mav.MAV_CMD_DO_SET_MODE, 1, GUIDED)
    assert g.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, math.nan).result == mav.MAV_RESULT_DENIED


def test_autopilot_version_home_and_message_requests() -> None:
    g = Gcs()
    g.fly(1.5)
    out = request(g, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    ver = of_type(out, "AUTOPILOT_VERSION")
    assert ver and ver[0].capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2, out
    assert not ver[0].capabilities & mav.MAV_PROTOCOL_CAPABILITY_FTP, "FTP advertised but not served"
    out = request(g, mav.MAVLINK_MSG_ID_HOME_POSITION)
    assert of_type(out, "HOME_POSITION"), out
    assert g.command(mav.MAV_CMD_REQUEST_MESSAGE, 9999).result == mav.MAV_RESULT_DENIED
    homes = of_type(g.fly(5.0), "HOME_POSITION")
    assert len(homes) == 5, f"HOME_POSITION repeated {len(homes)} times in 5 s (MAVSDK needs it to repeat)"


def test_set_message_interval_changes_a_stream_rate() -> None:
    g = Gcs()
    local, attitude = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mav.MAVLINK_MSG_ID_ATTITUDE
    assert g.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, local, 500_000).result == mav.MAV_RESULT_ACCEPTED
    assert g.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, -1).result == mav.MAV_RESULT_ACCEPTED
    g.fly(0.25)
    out = g.fly(10.0)
    n_local, n_att = len(of_type(out, "LOCAL_POSITION_NED")), len(of_type(out, "ATTITUDE"))
    assert n_local == 20, f"LOCAL_POSITION_NED at 2 Hz: {n_local} in 10 s (expected 20)"
    assert n_att == 0, f"ATTITUDE disabled but {n_att} sent"
    reply = g.send(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_GET_MESSAGE_INTERVAL, 0, local, 0, 0, 0, 0, 0, 0))
    assert of_type(reply, "MESSAGE_INTERVAL")[0].interval_us == 500_000


def test_mission_protocol_is_empty() -> None:
    g = Gcs()
    out = g.send(mav.MAVLink_mission_request_list_message(1, 1, mav.MAV_MISSION_TYPE_FENCE))
    count = of_type(out, "MISSION_COUNT")[0]
    assert (count.count, count.mission_type, count.target_system) == (0, mav.MAV_MISSION_TYPE_FENCE, 255)


# --- parameters ----------------------------------------------------------------------------
def test_param_list_read_and_set_and_the_value_takes_effect() -> None:
    g = Gcs()
    values = of_type(g.send(mav.MAVLink_param_request_list_message(1, 1)), "PARAM_VALUE")
    assert [v.param_index for v in values] == list(range(len(SPECS))) and values[0].param_count == len(SPECS)
    read = of_type(g.send(mav.MAVLink_param_request_read_message(1, 1, b"SIM_SPD_XY_MS", -1)), "PARAM_VALUE")
    assert read[0].param_value == pytest.approx(35.0), read
    echo = of_type(g.send(mav.MAVLink_param_set_message(1, 1, b"SIM_SPD_XY_MS", 5.0, REAL32)), "PARAM_VALUE")
    assert echo[0].param_value == 5.0, echo
    g.airborne()
    g.local_target(MASK_VELOCITY, vx=20.0)
    g.fly(5.0)
    speed = g.v.state.ground_speed_m_s
    assert speed == pytest.approx(5.0, abs=0.01), f"flies {speed:.2f} m/s with SIM_SPD_XY_MS = 5 (limit 5)"
    assert any("clipped vxy 20.0->5.0" in t for t in g.texts()), f"clipping not reported: {g.texts()}"
    echo = of_type(g.fly(0.5), "POSITION_TARGET_LOCAL_NED")[-1]
    assert echo.vx == pytest.approx(5.0), f"POSITION_TARGET_LOCAL_NED echoes vx {echo.vx}, flown 5.0"


def test_sim_seed_starts_a_new_episode_only_while_disarmed() -> None:
    g = Gcs()
    origin = g.v.referee.origin_ne_m.copy()
    g.send(mav.MAVLink_param_set_message(1, 1, b"SIM_SEED", 7.0, REAL32))
    assert g.v.referee.seed == 7 and not np.allclose(g.v.referee.origin_ne_m, origin), "SIM_SEED had no effect"
    g.airborne()
    echo = of_type(g.send(mav.MAVLink_param_set_message(1, 1, b"SIM_SEED", 8.0, REAL32)), "PARAM_VALUE")
    assert echo[0].param_value == 7.0 and g.v.referee.seed == 7, "SIM_SEED changed in flight"


# --- guided setpoints ----------------------------------------------------------------------
def test_non_finite_setpoints_are_rejected_and_the_previous_one_kept() -> None:
    g = Gcs()
    g.airborne()
    g.local_target(MASK_VELOCITY, vx=3.0)
    g.fly(0.5)
    g.local_target(MASK_VELOCITY, vx=math.nan)
    g.local_target(MASK_VELOCITY, vx=math.inf)
    g.fly(0.5)
    assert g.v.setpoint.vel_ned_m_s[0] == 3.0, f"setpoint replaced by {g.v.setpoint}"
    assert any("rejected: non-finite vx" in t for t in g.texts()), g.texts()
    g.fly(5.0)  # STATUSTEXT reports of rejections are rate-limited to one per 5 s
    g.local_target(MASK_VELOCITY & ~IGNORE_YAW, vx=4.0, yaw=math.nan)  # yaw used and NaN
    assert g.v.setpoint.vel_ned_m_s[0] == 3.0 and any("non-finite yaw" in t for t in g.texts()), g.texts()
    g.local_target(MASK_VELOCITY, vx=4.0, yaw=math.nan)  # yaw ignored: NaN allowed there
    assert g.v.setpoint.vel_ned_m_s[0] == 4.0, "a NaN in an ignored field made the setpoint rejected"


def test_local_position_target_is_reached() -> None:
    g = Gcs()
    g.airborne()
    g.local_target(MASK_POSITION, x=60.0, y=-40.0, z=-30.0)
    g.fly(30.0)
    err = math.dist(g.v.state.pos, (60.0, -40.0, -30.0))
    assert err < 0.2, f"{err:.2f} m from the position target after 30 s (> limit 0.2 m)"


def test_body_frames_rotate_by_yaw_and_offset_from_current_position() -> None:
    g = Gcs()
    g.airborne()
    g.local_target(MASK_POSITION & ~IGNORE_YAW, x=0.0, y=0.0, z=-20.0, yaw=math.pi / 2)  # face east
    g.fly(5.0)
    assert abs(g.v.state.yaw_rad - math.pi / 2) < 0.01, f"yaw {math.degrees(g.v.state.yaw_rad):.1f} deg"
    g.local_target(MASK_VELOCITY, frame=mav.MAV_FRAME_BODY_NED, vx=4.0)  # forward = east
    g.fly(5.0)
    s = g.v.state
    assert s.ve_m_s == pytest.approx(4.0, abs=0.05) and abs(s.vn_m_s) < 0.05, f"v = ({s.vn_m_s:.2f}, {s.ve_m_s:.2f})"
    start = s.pos
    g.local_target(MASK_POSITION, frame=mav.MAV_FRAME_BODY_OFFSET_NED, x=10.0, y=5.0, z=0.0)  # 10 fwd, 5 right
    g.fly(20.0)
    expect = (start[0] - 5.0, start[1] + 10.0, start[2])
    err = math.dist(g.v.state.pos, expect)
    assert err < 0.3, f"BODY_OFFSET_NED target missed by {err:.2f} m (> limit 0.3 m)"


def test_type_mask_is_honoured_per_axis() -> None:
    g = Gcs()
    g.airborne(alt_m=20.0)
    # Position z and velocity x/y used; position x/y, vz, acceleration, yaw and yaw rate ignored.
    mask = (
        mav.POSITION_TARGET_TYPEMASK_X_IGNORE
        | mav.POSITION_TARGET_TYPEMASK_Y_IGNORE
        | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE
        | IGNORE_ACCELERATION
        | IGNORE_YAW
        | IGNORE_YAW_RATE
    )
    g.local_target(mask, z=-35.0, vx=2.0, vy=1.0)
    g.fly(15.0)
    s = g.v.state
    assert abs(s.down_m + 35.0) < 0.3, f"z position not followed: down {s.down_m:.2f} m"
    assert (s.vn_m_s, s.ve_m_s) == pytest.approx((2.0, 1.0), abs=0.05)
    accel_xy_only = IGNORE_POSITION | IGNORE_VELOCITY | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE | IGNORE_YAW
    g.local_target(accel_xy_only | IGNORE_YAW_RATE, afx=-1.0, afy=0.0)
    v0 = g.v.state.vn_m_s
    g.fly(1.0)
    assert g.v.state.vn_m_s == pytest.approx(v0 - 1.0, abs=0.05), "acceleration setpoint not integrated"


def test_global_int_target_reaches_the_geodetic_point() -> None:
    g = Gcs()
    g.airborne()
    lat, lon, _ = g.v.frame.to_geodetic(80.0, 30.0, 0.0)
    g.send(
        mav.MAVLink_set_position_target_global_int_message(
            0,
            1,
            1,
            mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            MASK_POSITION,
            round(lat * 1e7),
            round(lon * 1e7),
            25.0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )
    )
    g.fly(30.0)
    err = math.dist(g.v.state.pos, (80.0, 30.0, -25.0))
    assert err < 0.3, f"GLOBAL_INT target missed by {err:.2f} m (> limit 0.3 m; degE7 is about 1 cm)"


def test_rtl_returns_home_lands_and_disarms() -> None:
    g = Gcs()
    g.airborne(alt_m=10.0)
    g.local_target(MASK_POSITION, x=150.0, y=50.0, z=-10.0)
    g.fly(25.0)
    assert g.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == mav.MAV_RESULT_ACCEPTED and g.v.mode == RTL
    alts = [m.relative_alt / 1000 for m in of_type(g.fly(80.0), "GLOBAL_POSITION_INT")]
    assert max(alts) > 14.5, f"RTL climbed to {max(alts):.1f} m only (RTL altitude 15 m)"
    dist = math.hypot(g.v.state.north_m, g.v.state.east_m)
    assert not g.v.armed and g.v.landed, f"RTL not finished: armed {g.v.armed}, alt {-g.v.state.down_m:.1f} m"
    assert dist < 1.0, f"landed {dist:.2f} m from home (> limit 1 m)"


def test_land_descends_and_brake_stops() -> None:
    g = Gcs()
    g.airborne(alt_m=6.0)
    g.local_target(MASK_VELOCITY, vx=10.0)
    g.fly(4.0)
    assert g.command(mav.MAV_CMD_DO_SET_MODE, 1, BRAKE).result == mav.MAV_RESULT_ACCEPTED
    g.fly(8.0)
    assert g.v.state.ground_speed_m_s < 0.2, f"BRAKE still at {g.v.state.ground_speed_m_s:.2f} m/s after 8 s"
    assert g.command(mav.MAV_CMD_NAV_LAND).result == mav.MAV_RESULT_ACCEPTED and g.v.mode == LAND
    g.fly(6.0 / 1.5 + 2.0)
    assert g.v.landed and not g.v.armed, f"LAND not finished: alt {-g.v.state.down_m:.2f} m"


def test_disarm_in_flight_is_refused_unless_forced() -> None:
    g = Gcs()
    g.airborne()
    assert g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == mav.MAV_RESULT_FAILED
    assert g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, DISARM_FORCE_MAGIC).result == mav.MAV_RESULT_ACCEPTED
    g.fly(5.0)
    assert g.v.landed and g.v.state.down_m == 0.0, "force-disarmed vehicle did not fall to the ground"


# --- world: hostiles and events ------------------------------------------------------------
def place(g: Gcs, north_m: float, east_m: float) -> None:
    """Teleport the (airborne) vehicle and hold there."""
    s = g.v.state
    s.north_m, s.east_m = north_m, east_m
    g.local_target(MASK_POSITION, x=north_m, y=east_m, z=s.down_m)


def test_hostiles_in_sensor_range_are_broadcast_as_adsb_vehicles_with_sensor_noise() -> None:
    g = Gcs(VehicleConfig(seed=3))
    g.airborne()
    ref = g.v.referee
    h0 = ref.world.h_pos[0, 0] - ref.origin_ne_m
    place(g, float(h0[0]) - 1_700.0, float(h0[1]))
    g.fly(2.0)
    w = ref.world
    visible = np.flatnonzero(w.visible[0])
    assert 0 in visible, "hostile 0 should be inside the 2 km sensor range"
    reports = of_type(request(g, mav.MAVLINK_MSG_ID_ADSB_VEHICLE), "ADSB_VEHICLE")  # this instant's measurements
    assert sorted(r.ICAO_address - ICAO_BASE for r in reports) == sorted(visible.tolist())
    r = next(r for r in reports if r.ICAO_address == ICAO_BASE)
    n, e, _ = g.v.frame.to_ned(r.lat * 1e-7, r.lon * 1e-7, r.altitude / 1000)
    meas = w.meas_pos[0, 0] - ref.origin_ne_m
    assert math.hypot(n - meas[0], e - meas[1]) < 0.05, "ADSB position is not the measured hostile position"
    true = w.h_pos[0, 0] - ref.origin_ne_m
    assert math.hypot(n - true[0], e - true[1]) > 0.0, "ADSB position has no sensor noise"
    speed = r.hor_velocity / 100
    assert speed == pytest.approx(float(np.hypot(*w.meas_vel[0, 0])), abs=0.01)
    assert r.flags & mav.ADSB_FLAGS_VALID_COORDS and r.flags & mav.ADSB_FLAGS_VALID_VELOCITY
    assert r.altitude == round((g.v.config.home.alt_m + 100.0) * 1000)
    periodic = of_type(g.fly(10.0), "ADSB_VEHICLE")
    assert 8 <= sum(r.ICAO_address == ICAO_BASE for r in periodic) <= 11, "hostile 0 not reported at 1 Hz"
    place(g, 0.0, 0.0)
    g.fly(2.0)
    far = of_type(request(g, mav.MAVLINK_MSG_ID_ADSB_VEHICLE), "ADSB_VEHICLE")
    assert len(far) == int(w.visible[0].sum()) < len(reports), "hostiles out of range were broadcast"


def scenario_texts(g: Gcs) -> list[tuple[int, str]]:
    return [(m.severity, m.text) for m in g.sent if m.get_type() == "STATUSTEXT" and m.text.startswith("Scenario")]


def test_scenario_events_are_reported_as_statustext_and_the_episode_ends_with_its_outcome() -> None:
    g = Gcs(VehicleConfig(seed=3))
    g.airborne()
    ref = g.v.referee
    h0 = ref.world.h_pos[0, 0] - ref.origin_ne_m
    place(g, float(h0[0]) - 1_200.0, float(h0[1]))
    g.fly(2.0)
    assert (mav.MAV_SEVERITY_WARNING, "Scenario: exposed to a hostile") in scenario_texts(g), scenario_texts(g)
    place(g, float(h0[0]) - 300.0, float(h0[1]))
    g.fly(2.0)
    attack = [(sev, t) for sev, t in scenario_texts(g) if "under attack" in t]
    assert attack and attack[0][0] == mav.MAV_SEVERITY_CRITICAL, scenario_texts(g)
    g.fly(30.0)
    assert ref.outcome == "shot_down", ref.outcome
    assert any("failed (shot_down)" in t for _, t in scenario_texts(g)), scenario_texts(g)
    ended_s, texts = ref.episode_time_s, len(scenario_texts(g))
    g.fly(10.0)
    assert ref.episode_time_s == ended_s and len(scenario_texts(g)) == texts, "the world moved after its outcome"
    assert g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, DISARM_FORCE_MAGIC).result == mav.MAV_RESULT_ACCEPTED
    g.fly(5.0)
    rearm = g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert rearm.result == mav.MAV_RESULT_FAILED, "armed again into a finished episode"
    assert any("scenario over (shot_down)" in t for t in g.texts()), g.texts()

    g2 = Gcs(VehicleConfig(seed=4))
    g2.airborne()
    tn, te = g2.v.referee.target_ne_m
    place(g2, tn, te)
    g2.fly(2.0)
    assert any(sev == mav.MAV_SEVERITY_NOTICE and "target reached" in t for sev, t in scenario_texts(g2))


def test_the_episode_clock_runs_only_while_armed() -> None:
    g = Gcs(VehicleConfig(seed=5))
    g.fly(20.0)
    assert g.v.referee.episode_time_s == 0.0, "episode time passed on the ground before arming"
    g.airborne()  # arms after 1.5 s more, then climbs for 9 s
    flown_s = g.v.referee.episode_time_s
    assert flown_s == 9.0, f"episode time {flown_s} s after 9 s armed"
    g.local_target(MASK_POSITION, x=0.0, y=0.0, z=0.0)
    g.command(mav.MAV_CMD_NAV_LAND)
    g.fly(30.0)
    assert not g.v.armed, "did not land and disarm"
    landed_s = g.v.referee.episode_time_s
    g.fly(20.0)
    assert g.v.referee.episode_time_s == landed_s, "episode time passed on the ground after landing"


def test_same_seed_and_inputs_give_identical_bytes() -> None:
    def run() -> bytes:
        g = Gcs(VehicleConfig(seed=11, epoch_unix_s=1.0))
        g.airborne()
        for k in range(50):
            g.local_target(MASK_VELOCITY & ~IGNORE_YAW_RATE, vx=5.0 + k * 0.1, vy=2.0, yaw_rate=0.1)
            g.fly(0.2)
        enc = mav.MAVLink(None, 1, 1)
        return b"".join(m.pack(enc) for m in g.sent)

    assert run() == run(), "two runs with the same seed and inputs differ"


def test_do_reposition_flies_to_the_point_as_a_ground_station_go_to() -> None:
    g = Gcs()
    g.airborne()
    lat, lon, _ = g.v.frame.to_geodetic(-70.0, 40.0, 0.0)
    cmd = mav.MAVLink_command_int_message(
        1,
        1,
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mav.MAV_CMD_DO_REPOSITION,
        0,
        0,
        -1,
        1,
        0,
        math.nan,
        round(lat * 1e7),
        round(lon * 1e7),
        30.0,
    )
    ack = of_type(g.send(cmd), "COMMAND_ACK")[0]
    assert ack.result == mav.MAV_RESULT_ACCEPTED, f"DO_REPOSITION answered {ack.result}"
    g.fly(30.0)
    err = math.dist(g.v.state.pos, (-70.0, 40.0, -30.0))
    assert err < 0.3, f"DO_REPOSITION target missed by {err:.2f} m (> limit 0.3 m)"


def test_messages_for_other_systems_or_components_are_ignored() -> None:
    g = Gcs()
    for target in ((2, 1), (1, mav.MAV_COMP_ID_GIMBAL)):
        out = g.send(mav.MAVLink_command_long_message(*target, mav.MAV_CMD_DO_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0))
        assert not of_type(out, "COMMAND_ACK") and g.v.mode == STABILIZE, f"acted on a command for {target}"
    out = g.send(mav.MAVLink_command_long_message(0, 0, mav.MAV_CMD_DO_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0))
    assert of_type(out, "COMMAND_ACK") and g.v.mode == GUIDED, "broadcast command not handled"


def test_scenario_state_is_streamed_as_named_values() -> None:
    g = Gcs(VehicleConfig(seed=5))
    g.airborne()
    values = {m.name: m.value for m in of_type(g.fly(1.0), "NAMED_VALUE_FLOAT")}
    tn, te = g.v.referee.target_ne_m
    assert values["tgt_n_m"] == pytest.approx(tn, abs=0.01) and values["tgt_e_m"] == pytest.approx(te, abs=0.01)
    assert values["outcome"] == 0.0 and values["ep_t_s"] > 0.0, values
    assert math.hypot(tn, te) > 3_000.0, "the target should be kilometres from the start (home)"


def test_the_vehicle_imports_no_policy_and_no_ground_station() -> None:
    """sim_vehicle may use the referee, the tlog and key file formats and the argument validators that
    know no command (icsrl_mav.validate, not the command line); only its test harness acts as a ground
    station."""
    allowed = (
        "icsrl_mav.errors",
        "icsrl_mav.geo",
        "icsrl_mav.scenario",
        "icsrl_mav.referee",
        "icsrl_mav.link.tlog",
        "icsrl_mav.link.signing_key",  # the key file format, shared with the ground station like the tlog's
        "icsrl_mav.validate",  # argument validators that know no command (shared with `icsrl`'s command line)
    )
    for path in sorted(SIM_VEHICLE_DIR.glob("*.py")):
        if path.name == "testing.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("icsrl_mav"):
                assert node.module in allowed, f"{path.name} imports {node.module}"
            if isinstance(node, ast.Import):
                assert not [a.name for a in node.names if a.name.startswith("icsrl_mav")], path.name
