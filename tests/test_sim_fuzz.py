"""10^4 random, corrupted and hostile frames, sent while the vehicle flies armed in GUIDED, do not
break it: it never flies a non-finite or out-of-limit command, and afterwards it answers and flies
a valid setpoint. The 10^5-frame version is a slow test (``--runslow``).

The mix: random bytes; valid frames with a flipped CRC; truncated frames; frames of every
message id the dialect knows with random payloads (correct CRC, so they reach the handlers;
targeted at the vehicle where the message has a target); the messages the vehicle acts on with
NaN, inf and huge values in every field; and legal but hostile ones: PARAM_SET of every
parameter anywhere in and far outside its range, mode changes, velocity setpoints far above the
limits. Vehicle time runs during the fuzzing: every :data:`STEP_EVERY` frames the fuzzer puts the
vehicle back into GUIDED, armed and airborne, and steps it, so most of the fuzzed frames meet a
vehicle flying in GUIDED (the fuzzed frames also step it, in whatever mode they left). A monitor
checks every physics tick: the state is finite, and while armed and flying the speeds and yaw
rate are within the limits in force on that tick (the horizontal acceleration too, on ticks
whose limits are those of the tick before: a lower speed limit brakes at once).
"""

from __future__ import annotations

import math
import random
import select
import socket
import struct
import time
from dataclasses import dataclass, field

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav
from pymavlink.generator.mavcrc import x25crc

from icsrl_mav.link.lockstep import LOCKSTEP_STEP_CMD, LockstepClient
from icsrl_mav.link.mavlink import GCS_COMPONENT_ID, GCS_SYSTEM_ID, connect
from icsrl_mav.link.setpoint import velocity_target
from sim_vehicle.config import VehicleConfig
from sim_vehicle.params import SPECS, initial_values
from sim_vehicle.testing import SimThread
from sim_vehicle.vehicle import (
    ARM_FORCE_MAGIC,
    BRAKE,
    DISARM_FORCE_MAGIC,
    GUIDED,
    LAND,
    LOITER,
    RTL,
    STREAM_IDS,
    Vehicle,
)

N_FRAMES = 10_000
SLOW_N_FRAMES = 100_000
SEED = 1234
STEP_EVERY = 40
STEP_S = 0.5
MODES = (GUIDED, GUIDED, GUIDED, LOITER, BRAKE, RTL, LAND, 0, 99)
LIMIT_TOL = 1e-6
BAD_FLOATS = (math.nan, math.inf, -math.inf, 1e38, -1e38, 0.0)
REAL32 = mav.MAV_PARAM_TYPE_REAL32
COMMANDS = (
    mav.MAV_CMD_COMPONENT_ARM_DISARM,
    mav.MAV_CMD_NAV_TAKEOFF,
    mav.MAV_CMD_DO_SET_MODE,
    mav.MAV_CMD_NAV_LAND,
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mav.MAV_CMD_DO_REPOSITION,
    mav.MAV_CMD_REQUEST_MESSAGE,
    mav.MAV_CMD_SET_MESSAGE_INTERVAL,
    mav.MAV_CMD_GET_MESSAGE_INTERVAL,
    mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    mav.MAV_CMD_GET_HOME_POSITION,
    LOCKSTEP_STEP_CMD,
    12345,  # no such command
)
LOCAL_FRAMES = (
    mav.MAV_FRAME_LOCAL_NED,
    mav.MAV_FRAME_LOCAL_OFFSET_NED,
    mav.MAV_FRAME_BODY_NED,
    mav.MAV_FRAME_BODY_OFFSET_NED,
    mav.MAV_FRAME_BODY_FRD,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,  # refused by the local message
)
GLOBAL_FRAMES = (
    mav.MAV_FRAME_GLOBAL,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mav.MAV_FRAME_GLOBAL_INT,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    mav.MAV_FRAME_LOCAL_NED,  # refused by the global message
)
SYNC_TS1 = 0x5EED_5EED_5EED
"""TIMESYNC ts1 of the marker that ends the fuzzing (the fuzzer's own TIMESYNCs are random)."""
SYNC_WALL_CAP_S = 30.0
FUZZED_IDS = [i for i in mav.mavlink_map if i != mav.MAVLINK_MSG_ID_SETUP_SIGNING]
"""Every message id but SETUP_SIGNING: while signing is off anyone may set a key (as ArduPilot),
and a random key would rightly lock the fuzzer out (tests/test_sim_signing.py covers it)."""
ALL_MASK_BITS = 1 << 12  # type_mask values 0 .. 4095 cover every POSITION_TARGET_TYPEMASK combination
HANDLED = (
    mav.MAVLINK_MSG_ID_COMMAND_LONG,
    mav.MAVLINK_MSG_ID_COMMAND_INT,
    mav.MAVLINK_MSG_ID_SET_MODE,
    mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
    mav.MAVLINK_MSG_ID_PARAM_SET,
    mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
    mav.MAVLINK_MSG_ID_MISSION_COUNT,
    mav.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL,
    mav.MAVLINK_MSG_ID_TIMESYNC,
)


def frame(msg_id: int, payload: bytes, seq: int) -> bytes:
    """A MAVLink 2 frame with a correct CRC (sysid 255, compid 190)."""
    ids = (GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    header = struct.pack("<BBBBBBBI", 0xFD, len(payload), 0, 0, seq & 0xFF, *ids, msg_id)[:10]
    crc = x25crc(header[1:] + payload)
    crc.accumulate(bytes([mav.mavlink_map[msg_id].crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


def random_payload_frame(rng: random.Random, encoder: mav.MAVLink, seq: int) -> bytes:
    msg_id = rng.choice(HANDLED) if rng.random() < 0.5 else rng.choice(FUZZED_IDS)
    cls = mav.mavlink_map[msg_id]
    size = cls.unpacker.size
    # MAVLink 2 drops trailing zero bytes, so any length up to the full payload is valid on the wire.
    raw = frame(msg_id, rng.randbytes(size if rng.random() < 0.5 else rng.randrange(1, size + 1)), seq)
    if "target_system" in cls.fieldnames and rng.random() < 0.8:
        try:
            msg = encoder.decode(bytearray(raw))
            msg.target_system = 1
            if "target_component" in cls.fieldnames:
                msg.target_component = 1
            return msg.pack(encoder)
        except (mav.MAVError, struct.error, ValueError, TypeError, UnicodeError):
            return raw
    return raw


def bad_value_messages(rng: random.Random) -> list[mav.MAVLink_message]:
    f = lambda: rng.choice(BAD_FLOATS)  # noqa: E731
    return [
        mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, rng.choice(LOCAL_FRAMES), rng.randrange(0, ALL_MASK_BITS), *[f() for _ in range(11)]
        ),
        mav.MAVLink_set_position_target_global_int_message(
            0,
            1,
            1,
            rng.choice(GLOBAL_FRAMES),
            rng.randrange(0, ALL_MASK_BITS),
            rng.randrange(-(2**31), 2**31),
            rng.randrange(-(2**31), 2**31),
            *[f() for _ in range(9)],
        ),
        mav.MAVLink_command_long_message(1, 1, rng.choice(COMMANDS), 0, *[f() for _ in range(7)]),
        mav.MAVLink_command_int_message(
            1,
            1,
            0,
            rng.choice(COMMANDS),
            0,
            0,
            *[f() for _ in range(4)],
            rng.randrange(-(2**31), 2**31),
            rng.randrange(-(2**31), 2**31),
            f(),
        ),
        mav.MAVLink_param_set_message(1, 1, rng.choice(SPECS).name.encode(), f(), REAL32),
    ]


def legal_hostile_messages(rng: random.Random) -> list[mav.MAVLink_message]:
    """Well-formed messages a careless or hostile ground station may send: they are obeyed, and
    the vehicle must stay within whatever limits they leave in force."""
    spec = rng.choice(SPECS)
    span = spec.max_value - spec.min_value
    value = rng.uniform(spec.min_value - span, spec.max_value + span)
    speed = rng.uniform(-100.0, 100.0)
    return [
        mav.MAVLink_param_set_message(1, 1, spec.name.encode(), value, REAL32),
        mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, rng.choice(MODES), 0, 0, 0, 0, 0),
        velocity_target(speed, rng.uniform(-100.0, 100.0), rng.uniform(-20.0, 20.0), rng.uniform(-10.0, 10.0)),
    ]


def rearm_messages() -> list[mav.MAVLink_message]:
    """Back to GUIDED, armed (forced), taking off to 10 m: the fuzzing meets a flying vehicle."""
    cmd = mav.MAVLink_command_long_message
    return [
        mav.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", 30.0, REAL32),
        cmd(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0),
        cmd(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, ARM_FORCE_MAGIC, 0, 0, 0, 0, 0),
        cmd(1, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 10),
    ]


def step_message() -> mav.MAVLink_message:
    return mav.MAVLink_command_long_message(1, 1, LOCKSTEP_STEP_CMD, 0, 1, STEP_S, 0, 0, 0, 0, 0)


def fuzz_frames(n: int) -> list[bytes]:
    """``n`` fuzzed frames (plus the steps and re-arms between them) and a final valid HEARTBEAT."""
    rng = random.Random(SEED)
    encoder = mav.MAVLink(None, GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    template = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(encoder)
    frames: list[bytes] = []
    fuzzed = 0
    while fuzzed < n:
        if fuzzed % STEP_EVERY == 0:
            frames.extend(m.pack(encoder) for m in rearm_messages())
            frames.append(step_message().pack(encoder))
        before = len(frames)
        kind = rng.randrange(6)
        if kind == 0:
            frames.append(rng.randbytes(rng.randrange(1, 300)))
        elif kind == 1:
            good = random_payload_frame(rng, encoder, len(frames))
            frames.append(good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]]))
        elif kind == 2:
            good = random_payload_frame(rng, encoder, len(frames))
            frames.append(good[: rng.randrange(1, len(good))])
        elif kind == 3:
            frames.append(random_payload_frame(rng, encoder, len(frames)))
        elif kind == 4:
            frames.extend(msg.pack(encoder) for msg in bad_value_messages(rng))
        else:
            frames.extend(msg.pack(encoder) for msg in legal_hostile_messages(rng))
        fuzzed += len(frames) - before
    frames.append(template)
    return frames


@dataclass
class LimitMonitor:
    """Checks every physics tick of ``vehicle`` (wraps its ``tick``): finite state, and speeds,
    yaw rate and horizontal acceleration within the limits in force while armed and flying."""

    vehicle: Vehicle
    violations: list[str] = field(default_factory=list)
    ticks: int = 0
    flying_guided: int = 0
    counting: bool = True
    """Count ticks (and those flying in GUIDED) while True: the fuzzing phase."""
    _previous_limits: object = None
    """The limits of the previous tick: a lower speed limit brakes at once, beyond the acceleration limit."""

    def __post_init__(self) -> None:
        self._tick = self.vehicle.tick
        self.vehicle.tick = self.tick  # type: ignore[method-assign]

    def tick(self) -> None:
        v = self.vehicle
        was_flying = v.armed and not v.landed
        self._tick()
        self.ticks += self.counting
        s, lim = v.state, v.limits
        steady = lim == self._previous_limits
        self._previous_limits = lim
        values = vars(s).values()
        if not all(math.isfinite(x) for x in values):
            self.violations.append(f"t={v.t_s:.2f}: non-finite state {vars(s)}")
            return
        if not (v.armed and not v.landed and was_flying):
            return
        self.flying_guided += self.counting and v.mode == GUIDED
        checks = [
            (s.ground_speed_m_s, lim.speed_xy_max_m_s, "ground speed"),
            (-s.vd_m_s, lim.speed_up_max_m_s, "climb rate"),
            (s.vd_m_s, lim.speed_down_max_m_s, "descent rate"),
            (abs(s.yaw_rate_rad_s), lim.yaw_rate_max_rad_s, "yaw rate"),
        ]
        if steady and lim.velocity_tc_s > 0:
            checks.append((math.hypot(s.an_m_s2, s.ae_m_s2), lim.accel_xy_max_m_s2, "horizontal acceleration"))
        for value, limit, what in checks:
            if value > limit * (1 + LIMIT_TOL) + LIMIT_TOL:
                self.violations.append(f"t={v.t_s:.2f}: {what} {value:.4g} above its limit {limit:.4g}")


def drain(sock: socket.socket) -> None:
    """Discard what the vehicle has sent so far (keeps its send buffer from filling up)."""
    while select.select([sock], [], [], 0.0)[0]:
        if not sock.recv(1 << 20):
            return


def send_draining(sock: socket.socket, data: bytes) -> None:
    """Send ``data`` on the non-blocking socket, discarding what the vehicle sends meanwhile (it
    reads a bounded amount per poll, so a fast sender waits for it here)."""
    view = memoryview(data)
    deadline = time.monotonic() + SYNC_WALL_CAP_S
    while view:
        assert time.monotonic() < deadline, f"the vehicle took no data for {SYNC_WALL_CAP_S} s (wall)"
        readable, writable, _ = select.select([sock], [sock], [], 0.5)
        if readable:
            drain(sock)
        if writable:
            try:
                view = view[sock.send(view) :]
            except BlockingIOError:
                continue
    drain(sock)


def discard_until_timesync_answer(sock: socket.socket, ts1: int) -> None:
    """Discard everything up to the vehicle's answer to our TIMESYNC ``ts1``: the vehicle handles
    messages in arrival order, so every answer to a fuzzed frame came before it."""
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    deadline = time.monotonic() + SYNC_WALL_CAP_S
    while time.monotonic() < deadline:
        if not select.select([sock], [], [], 0.5)[0]:
            continue
        data = sock.recv(1 << 20)
        assert data, "the vehicle closed the connection"
        if any(m.get_type() == "TIMESYNC" and m.ts1 == ts1 for m in parser.parse_buffer(data) or []):
            return
    raise AssertionError(f"no answer to TIMESYNC {ts1:#x} within {SYNC_WALL_CAP_S} s (wall)")


def test_vehicle_flying_in_guided_survives_ten_thousand_bad_frames_then_answers_and_flies() -> None:
    fuzz_then_fly(N_FRAMES)


@pytest.mark.slow
def test_vehicle_flying_in_guided_survives_a_hundred_thousand_bad_frames_then_answers_and_flies() -> None:
    fuzz_then_fly(SLOW_N_FRAMES)


def fuzz_then_fly(n_frames: int) -> None:
    with SimThread(VehicleConfig(), lockstep=True) as sim:
        monitor = LimitMonitor(sim.vehicle)
        fc = LockstepClient(connect(sim.address), timeout_wall_s=30.0)
        sock: socket.socket = fc.conn.port
        try:
            fc.step(1, 1.5)  # pre-arm checks pass
            frames = fuzz_frames(n_frames)
            for i in range(0, len(frames), 50):
                send_draining(sock, b"".join(frames[i : i + 50]))
            # Resynchronise: junk may leave half a frame in the vehicle's parser, and the answers
            # to fuzzed commands must not be mistaken for answers to ours.
            for _ in range(30):  # 30 x 21 bytes > the longest frame a junk header can announce
                fc.conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            fc.conn.mav.timesync_send(0, SYNC_TS1)
            discard_until_timesync_answer(sock, SYNC_TS1)
            monitor.counting = False
            fc.conn.mav = mav.MAVLink(fc.conn, GCS_SYSTEM_ID, GCS_COMPONENT_ID)
            fc.step(1, 0.1)
            assert sim.server.handler_errors == 0, f"{sim.server.handler_errors} handler exceptions during fuzzing"
            assert sim.server.bad_frames > 0, "no bad frames detected: the fuzzer did not reach the parser"

            ack = fc.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            assert ack.result == mav.MAV_RESULT_ACCEPTED, f"REQUEST_MESSAGE after fuzzing answered {ack.result}"

            fly_one_setpoint(fc)
            assert sim.server.handler_errors == 0, f"{sim.server.handler_errors} handler exceptions"
        finally:
            fc.close()
    assert not monitor.violations, f"{len(monitor.violations)} limit violations, first: {monitor.violations[:3]}"
    assert monitor.flying_guided > monitor.ticks / 2, (
        f"{monitor.flying_guided} of {monitor.ticks} fuzzed ticks flying in GUIDED: the fuzzing missed a flying vehicle"
    )


def fly_one_setpoint(fc: LockstepClient) -> None:
    """Restore parameters and streams, land whatever the fuzzer did, take off and fly a velocity setpoint."""
    for msg_id in STREAM_IDS.values():
        ack = fc.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 0)
        assert ack.result == mav.MAV_RESULT_ACCEPTED, f"SET_MESSAGE_INTERVAL {msg_id} default answered {ack.result}"
    for name, value in initial_values(VehicleConfig()).items():
        if name != "SIM_SEED":
            fc.conn.mav.param_set_send(1, 1, name.encode(), value, REAL32)
    fc.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, DISARM_FORCE_MAGIC)
    fc.latest.pop("EXTENDED_SYS_STATE", None)  # one from before the fuzzing must not count
    on_ground = fc.step_until(
        lambda m: m["EXTENDED_SYS_STATE"].landed_state == mav.MAV_LANDED_STATE_ON_GROUND, limit_s=120, step_s=1.0
    )
    assert on_ground is not None, "vehicle not on the ground 120 s after a forced disarm"
    assert fc.command(mav.MAV_CMD_DO_SET_MODE, 1, mav.COPTER_MODE_GUIDED).result == mav.MAV_RESULT_ACCEPTED
    assert fc.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, ARM_FORCE_MAGIC).result == mav.MAV_RESULT_ACCEPTED
    assert fc.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10).result == mav.MAV_RESULT_ACCEPTED
    assert fc.step_until(lambda m: m["GLOBAL_POSITION_INT"].relative_alt > 9_500, limit_s=20, step_s=0.5) is not None
    start = fc.latest["LOCAL_POSITION_NED"]
    for _ in range(30):
        fc.send(velocity_target(0.0, 5.0))
        fc.step(1, 0.1)
    end = fc.latest["LOCAL_POSITION_NED"]
    assert abs(end.vy - 5.0) < 0.3, f"east velocity {end.vy:.2f} m/s after 3 s of a 5 m/s setpoint"
    assert end.y - start.y > 10.0, f"moved {end.y - start.y:.1f} m east in 3 s at 5 m/s"
