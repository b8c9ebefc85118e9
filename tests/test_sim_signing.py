"""MAVLink2 signing on the vehicle, as ArduPilot does it: with a key set, only frames signed with
it are obeyed (unsigned, wrongly signed and replayed ones are dropped and counted), the vehicle
signs what it sends, and SETUP_SIGNING is taken only while signing is off or over a signed frame.
Clients without the key cannot lock a keyed station out: a frame the vehicle signed and a client
echoes back is refused as a reflection and takes no stream slot, the stream table retires its
least recently used stream instead of refusing a new one, and a new TCP client closes the oldest
one that never sent an accepted frame rather than being refused.

Each test reads the parameter it tried to change back over a correctly signed link, so "not
applied" is the vehicle's own answer, not a missing reply.
"""

from __future__ import annotations

import hashlib
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.link.lockstep import LockstepClient
from icsrl_mav.link.mavlink import GCS_COMPONENT_ID, GCS_SYSTEM_ID, connect
from icsrl_mav.link.session import LockstepSession
from icsrl_mav.link.signing_key import read_signing_key
from icsrl_mav.runtime import open_session
from sim_vehicle.config import VehicleConfig
from sim_vehicle.params import initial_values
from sim_vehicle.server import MAX_TCP_CLIENTS
from sim_vehicle.signing import BAD_SIGNATURE, MAX_STREAMS, REFLECTED, REPLAY, UNSIGNED, Signing
from sim_vehicle.testing import SimThread, VehicleProcess

KEY = hashlib.sha256(b"icsrl test key").digest()
OTHER_KEY = hashlib.sha256(b"somebody else").digest()
REAL32 = mav.MAV_PARAM_TYPE_REAL32
PARAM = b"SIM_SPD_XY_MS"
DEFAULT_SPEED = initial_values(VehicleConfig())["SIM_SPD_XY_MS"]
WALL_CAP_S = 10.0


def read_param(fc: LockstepClient, name: bytes = PARAM) -> float:
    """The vehicle's value of ``name``, asked over ``fc`` (a PARAM_VALUE answers within one step)."""
    fc.conn.mav.param_request_read_send(1, 1, name, -1)
    deadline = time.monotonic() + WALL_CAP_S
    while time.monotonic() < deadline:
        for msg in fc.step(1, 0.05).messages:
            if msg.get_type() == "PARAM_VALUE" and msg.param_id == name.decode():
                return float(msg.param_value)
    raise AssertionError(f"no PARAM_VALUE {name.decode()} within {WALL_CAP_S} s (wall)")


def wait_param(fc: LockstepClient, value: float) -> float:
    """Read the parameter until it is ``value`` (wall cap): a frame sent on another link may be read
    by the vehicle after this link's request. Returns the last value read."""
    deadline = time.monotonic() + WALL_CAP_S
    got = read_param(fc)
    while got != value and time.monotonic() < deadline:
        got = read_param(fc)
    return got


def param_set_frame(encoder: mav.MAVLink, value: float) -> bytes:
    return mav.MAVLink_param_set_message(1, 1, PARAM, value, REAL32).pack(encoder)


def signed_encoder(key: bytes, link_id: int = 7) -> mav.MAVLink:
    enc = mav.MAVLink(None, GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    enc.signing.secret_key = key
    enc.signing.sign_outgoing = True
    enc.signing.link_id = link_id
    enc.signing.timestamp = int((time.time() - 1_420_070_400) * 100_000)
    return enc


def raw_client(sim: SimThread) -> socket.socket:
    return socket.create_connection(("127.0.0.1", sim.port), timeout=WALL_CAP_S)


def wait_rejected(sim: SimThread, reason: str, count: int) -> None:
    """Wait (wall cap) until the vehicle has refused ``count`` frames for ``reason``."""
    deadline = time.monotonic() + WALL_CAP_S
    while sim.server.signing.rejected[reason] < count and time.monotonic() < deadline:
        time.sleep(0.01)
    assert sim.server.signing.rejected[reason] == count, dict(sim.server.signing.rejected)


def test_with_the_right_key_commands_are_obeyed_and_everything_the_vehicle_sends_is_signed() -> None:
    with SimThread(signing_key=KEY) as sim:
        fc = LockstepClient(connect(sim.address, signing_key=KEY))
        try:
            fc.conn.mav.param_set_send(1, 1, PARAM, 12.0, REAL32)
            assert read_param(fc) == 12.0, "a PARAM_SET signed with the vehicle's key was not applied"
            frames = fc.step(1, 1.0).messages
            assert frames, "no telemetry in 1 s of vehicle time"
            unsigned = [m.get_type() for m in frames if not m.get_signed()]
            assert not unsigned, f"the vehicle sent unsigned frames: {unsigned[:5]}"
            assert sim.server.signing.accepted > 0 and not sim.server.signing.rejected
        finally:
            fc.close()


@pytest.mark.parametrize(
    ("encoder", "reason"),
    [
        (mav.MAVLink(None, GCS_SYSTEM_ID, GCS_COMPONENT_ID), UNSIGNED),
        (signed_encoder(OTHER_KEY), BAD_SIGNATURE),
    ],
    ids=["unsigned", "wrong-key"],
)
def test_an_unsigned_or_wrongly_signed_param_set_is_dropped_and_counted(encoder: mav.MAVLink, reason: str) -> None:
    with SimThread(signing_key=KEY) as sim:
        fc = LockstepClient(connect(sim.address, signing_key=KEY))
        attacker = raw_client(sim)
        try:
            for _ in range(3):
                attacker.sendall(param_set_frame(encoder, 3.0))
            wait_rejected(sim, reason, 3)
            value = read_param(fc)
            assert value == DEFAULT_SPEED, f"{reason} PARAM_SET applied: SIM_SPD_XY_MS = {value}"
        finally:
            attacker.close()
            fc.close()


def test_a_replayed_signed_frame_is_dropped_and_counted() -> None:
    with SimThread(signing_key=KEY) as sim:
        fc = LockstepClient(connect(sim.address, signing_key=KEY))
        eavesdropper = raw_client(sim)
        try:
            recorded = param_set_frame(signed_encoder(KEY), 7.0)
            eavesdropper.sendall(recorded)
            rejected = sim.server.signing.rejected
            assert wait_param(fc, 7.0) == 7.0, f"the original signed frame was not applied ({dict(rejected)})"
            fc.conn.mav.param_set_send(1, 1, PARAM, 20.0, REAL32)
            assert read_param(fc) == 20.0
            eavesdropper.sendall(recorded)  # the same bytes again: same stream, same timestamp
            wait_rejected(sim, REPLAY, 1)
            value = read_param(fc)
            assert value == 20.0, f"replayed PARAM_SET applied: SIM_SPD_XY_MS = {value}"
        finally:
            eavesdropper.close()
            fc.close()


def test_setup_signing_is_taken_while_signing_is_off_and_then_only_when_signed() -> None:
    with SimThread() as sim:
        plain = LockstepClient(connect(sim.address))
        try:
            plain.conn.mav.setup_signing_send(1, 1, list(KEY), 0)
            plain.conn.mav.param_set_send(1, 1, PARAM, 4.0, REAL32)  # unsigned, after the key: dropped
            wait_rejected(sim, UNSIGNED, 1)
            assert sim.server.signing.active, "SETUP_SIGNING over an unsigned link while signing was off not taken"

            signed = LockstepClient(connect(sim.address, signing_key=KEY))
            try:
                assert read_param(signed) == DEFAULT_SPEED, "an unsigned PARAM_SET was applied after SETUP_SIGNING"
                plain.conn.mav.setup_signing_send(1, 1, list(OTHER_KEY), 0)  # unsigned: dropped, key unchanged
                wait_rejected(sim, UNSIGNED, 2)
                assert read_param(signed) == DEFAULT_SPEED
                assert sim.server.signing.key == KEY, "an unsigned SETUP_SIGNING changed the key"

                signed.conn.mav.setup_signing_send(1, 1, [0] * 32, 0)  # signed with the key: signing off
                deadline = time.monotonic() + WALL_CAP_S
                while sim.server.signing.active and time.monotonic() < deadline:
                    time.sleep(0.01)
                assert not sim.server.signing.active, "a signed SETUP_SIGNING with a zero key did not turn it off"
            finally:
                signed.close()
            plain.conn.mav.param_set_send(1, 1, PARAM, 4.0, REAL32)
            assert read_param(plain) == 4.0, "signing off, yet an unsigned PARAM_SET was not applied"
        finally:
            plain.close()


def test_radio_status_is_the_one_kind_accepted_unsigned() -> None:
    signing = Signing(KEY, clock=lambda: 1000)
    plain = mav.MAVLink(None, 51, 68)
    radio = mav.MAVLink_radio_status_message(200, 180, 100, 50, 40, 0, 0).pack(plain)
    heartbeat = mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(plain)
    assert signing.accept(radio, mav.MAVLINK_MSG_ID_RADIO_STATUS, 51, 68) is None
    assert signing.accept(heartbeat, mav.MAVLINK_MSG_ID_HEARTBEAT, 51, 68) == UNSIGNED


def test_a_forged_frame_cannot_move_the_replay_window() -> None:
    """The signature is checked before the timestamp is believed (pymavlink's order is the other
    way round): a wrongly signed frame with a far-future timestamp leaves the stream usable."""
    signing = Signing(KEY, clock=lambda: 1000)
    good = signed_encoder(KEY, link_id=3)
    forged = signed_encoder(OTHER_KEY, link_id=3)
    good.signing.timestamp = forged.signing.timestamp = 5000
    first = mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(good)
    assert signing.accept(first, 0, GCS_SYSTEM_ID, GCS_COMPONENT_ID) is None
    forged.signing.timestamp = 2**47
    assert signing.accept(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(forged), 0, 255, 190) == BAD_SIGNATURE
    later = mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(good)
    assert signing.accept(later, 0, GCS_SYSTEM_ID, GCS_COMPONENT_ID) is None, "forged timestamp moved the window"


def test_a_signed_vehicle_process_talks_to_a_signed_ground_station_only(tmp_path: Path) -> None:
    key_file = tmp_path / "key.hex"
    key_file.write_text(KEY.hex() + "\n")
    assert read_signing_key(key_file) == KEY
    with VehicleProcess([sys.executable, "-m", "sim_vehicle"], "--lockstep", "--signing-key-file", str(key_file)) as v:
        deadline = time.monotonic() + WALL_CAP_S  # the line after the port is read by a drain thread
        while not any("signing on" in line for line in v.output) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert any("signing on" in line for line in v.output), v.output
        fc = LockstepClient(connect(v.address, signing_key=KEY))
        try:
            fc.conn.mav.param_set_send(1, 1, PARAM, 9.0, REAL32)
            assert read_param(fc) == 9.0
        finally:
            fc.close()


@pytest.mark.parametrize(
    ("content", "message"),
    [("abc", "not hex digits"), ("00" * 16, "16 bytes, expected 32"), ("zz" * 32, "not hex digits")],
)
def test_a_bad_key_file_is_refused_before_start(tmp_path: Path, content: str, message: str) -> None:
    key_file = tmp_path / "key.hex"
    key_file.write_text(content)
    run = subprocess.run(
        [sys.executable, "-m", "sim_vehicle", "--signing-key-file", str(key_file), "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2, run.stderr
    assert message in run.stderr and "Traceback" not in run.stderr, run.stderr


def test_icsrl_fly_flies_a_whole_mission_over_a_signed_link(tmp_path: Path) -> None:
    key_file = tmp_path / "key.hex"
    key_file.write_text(KEY.hex())
    signing = ("--signing-key-file", str(key_file))
    with VehicleProcess([sys.executable, "-m", "sim_vehicle"], "--lockstep", "--seed", "2", *signing) as vehicle:
        fly = [sys.executable, "-m", "icsrl_mav", "fly", "--connect", vehicle.address, "--method", "straight"]
        done = subprocess.run(
            [*fly, *signing, "--json", str(tmp_path / "s.json")],
            capture_output=True,
            text=True,
            timeout=180,
        )
    assert done.returncode == 0, done.stdout + done.stderr
    assert '"outcome": "success"' in (tmp_path / "s.json").read_text()


KEYLESS_CLIENTS = 20
"""More than MAX_TCP_CLIENTS and than the stream table (16 each)."""


def echo_one_vehicle_frame(sim: SimThread) -> socket.socket:
    """A client without the key: connect, read the first frame the vehicle signed (the HEARTBEAT a
    lockstep vehicle sends a new client) and send it back unchanged (valid signature, fresh
    timestamp, the vehicle's own system id and this link's ``link_id``)."""
    sock = raw_client(sim)
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    deadline = time.monotonic() + WALL_CAP_S
    while time.monotonic() < deadline:
        data = sock.recv(4096)
        assert data, "the vehicle closed a new client before its first frame"
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() != "BAD_DATA":
                frame = bytes(msg.get_msgbuf())
                assert frame[2] & mav.MAVLINK_IFLAG_SIGNED, f"the vehicle sent an unsigned {msg.get_type()}"
                sock.sendall(frame)
                return sock
    raise AssertionError(f"no frame from the vehicle within {WALL_CAP_S} s (wall)")


def keyless_echoes(sim: SimThread, count: int, keep_open: bool) -> list[socket.socket]:
    """``count`` keyless clients that each echo one vehicle-signed frame (each one refused before
    the next connects); closed at once unless ``keep_open``."""
    start = sim.server.signing.rejected[REFLECTED]
    socks = []
    for i in range(count):
        sock = echo_one_vehicle_frame(sim)
        wait_rejected(sim, REFLECTED, start + i + 1)
        if keep_open:
            socks.append(sock)
        else:
            sock.close()
    return socks


def assert_keyed_station_works(sim: SimThread) -> None:
    """A ground station with the key connects now and gets HEARTBEAT, telemetry, a COMMAND_ACK
    and its PARAM_SET applied."""
    fc = LockstepClient(connect(sim.address, signing_key=KEY))
    try:
        frames = fc.step(10, 0.1)  # the step request is a COMMAND_LONG: step() returns on its ACK
        kinds = {m.get_type() for m in frames.messages}
        assert {"HEARTBEAT", "LOCAL_POSITION_NED"} <= kinds, f"keyed station got only {sorted(kinds)}"
        assert frames.time_boot_ms > 0, "no COMMAND_ACK with the vehicle time"
        fc.conn.mav.param_set_send(1, 1, PARAM, 11.0, REAL32)
        assert read_param(fc) == 11.0, "the keyed station's PARAM_SET was not applied"
    finally:
        fc.close()


def test_keyless_clients_echoing_vehicle_frames_cannot_lock_out_a_keyed_station() -> None:
    """Issue 24: 16 keyless clients that each echoed one vehicle-signed frame filled the 16-entry
    stream table for good, and every keyed station connecting afterwards got nothing."""
    with SimThread(signing_key=KEY) as sim:
        keyless_echoes(sim, KEYLESS_CLIENTS, keep_open=False)
        assert not sim.server.signing.streams, f"a reflected frame took a stream slot: {sim.server.signing.streams}"
        assert_keyed_station_works(sim)

        # The same with the keyless clients still connected: more than MAX_TCP_CLIENTS of them.
        held = keyless_echoes(sim, KEYLESS_CLIENTS, keep_open=True)
        try:
            assert sim.server.signing.rejected[REFLECTED] == 2 * KEYLESS_CLIENTS
            assert sim.server.evicted_clients == KEYLESS_CLIENTS - MAX_TCP_CLIENTS
            assert_keyed_station_works(sim)
            assert sim.server.refused_clients == 0, "a keyed station was refused for the keyless ones"
            assert sim.server.evicted_clients == KEYLESS_CLIENTS - MAX_TCP_CLIENTS + 1
        finally:
            for sock in held:
                sock.close()


def test_a_keyed_session_opened_after_keyless_echoes_flies() -> None:
    """What ``icsrl fly`` does first (runtime.open_session: connect, check the vehicle, find
    lockstep, read and set parameters), after more keyless echoing clients than table slots; it
    exited 2 on this before the fix."""
    with SimThread(signing_key=KEY) as sim:
        keyless_echoes(sim, KEYLESS_CLIENTS, keep_open=False)
        session = open_session(sim.address, signing_key=KEY, heartbeat_wall_s=WALL_CAP_S)
        try:
            assert isinstance(session, LockstepSession), type(session)
            assert session.set_param("SIM_SPD_XY_MS", 8.0) == 8.0
            ack = session.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION)
            assert ack.result == mav.MAV_RESULT_ACCEPTED, ack
            session.advance(1.0)
        finally:
            session.close()
        assert not sim.server.signing.rejected.keys() - {REFLECTED}, dict(sim.server.signing.rejected)


def heartbeat_frame(enc: mav.MAVLink) -> bytes:
    return mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(enc)


def test_the_stream_table_retires_its_least_recently_used_stream_and_keeps_its_replay_floor() -> None:
    now = int((time.time() - 1_420_070_400) * 100_000)
    signing = Signing(KEY, clock=lambda: now, own=(1, 1))
    stations = [signed_encoder(KEY, link_id=i) for i in range(MAX_STREAMS + 4)]
    first = [heartbeat_frame(enc) for enc in stations]
    for i, frame in enumerate(first):
        assert signing.accept(frame, 0, GCS_SYSTEM_ID, GCS_COMPONENT_ID, link=i) is None, f"station {i} refused"
    assert len(signing.streams) == MAX_STREAMS, "the table grew past MAX_STREAMS"
    assert signing.accept(first[0], 0, GCS_SYSTEM_ID, GCS_COMPONENT_ID, link=99) == REPLAY, "retired stream replayed"
    assert signing.accept(heartbeat_frame(stations[0]), 0, GCS_SYSTEM_ID, GCS_COMPONENT_ID, link=0) is None

    signing.forget_link(0)  # station 0's connection closed: its stream goes, its floor stays
    assert (0, GCS_SYSTEM_ID, GCS_COMPONENT_ID) not in signing.streams
    assert signing.accept(first[0], 0, GCS_SYSTEM_ID, GCS_COMPONENT_ID, link=5) == REPLAY

    vehicle = signed_encoder(KEY, link_id=3)
    vehicle.srcSystem = vehicle.srcComponent = 1
    reflected = heartbeat_frame(vehicle)
    before = dict(signing.streams)
    assert signing.accept(reflected, 0, 1, 1, link=3) == REFLECTED
    assert signing.streams == before, "a reflected frame changed the stream table"
