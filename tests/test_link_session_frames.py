"""The session's own exchanges with the vehicle (parameter reads, commands) against a real
``sim_vehicle`` over TCP loopback: every frame that arrives while they wait is taken (logged and
decoded), and a command resent for want of its answer counts its confirmation up (MAVLink's
COMMAND_LONG ``confirmation``: 0 the first time, +1 on each resend).

Both were bugs found by reading (issue 26): parameters were read with pymavlink's
``recv_match(type=...)``, which throws away every other frame for as long as it waits, so those
frames never reached the tlog or the telemetry; the resend loop always sent confirmation 0.
"""

from __future__ import annotations

import itertools
import sys
from collections import defaultdict
from pathlib import Path

from faultproxy import FaultProxy, Faults, never  # tests/faultproxy.py
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.link.mavlink import connect
from icsrl_mav.link.session import RealtimeSession
from icsrl_mav.link.tlog import read_tlog
from sim_vehicle.testing import VehicleProcess

SIM = [sys.executable, "-m", "sim_vehicle"]


def _logged(path: Path) -> list[mav.MAVLink_message]:
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    out = []
    for record in read_tlog(path):
        out.extend(m for m in parser.parse_buffer(record.frame) or [] if m.get_type() != "BAD_DATA")
    return out


def test_a_parameter_read_takes_every_frame_that_arrives_while_it_waits(tmp_path: Path) -> None:
    """2 s waiting for a parameter the vehicle does not have: the vehicle's frames of those 2 s
    are all in the tlog (each of its senders' sequence numbers without a gap: TCP loses nothing)
    and in the telemetry."""
    tlog = tmp_path / "params.tlog"
    with VehicleProcess(SIM, "--speedup", "1") as vehicle:
        session = RealtimeSession(connect(vehicle.address), tlog)
        try:
            session.advance(0.5)
            before = session.received
            assert session.first_param(("NO_SUCH_PARAM",), 2.0, tries=1) is None
            during = session.received - before
        finally:
            session.close()
    frames = [m for m in _logged(tlog) if m.get_srcSystem() == 1]
    assert during > 40, during  # 2 s of a vehicle streaming at 10-50 Hz
    by_sender: dict[tuple[int, int], list[int]] = defaultdict(list)
    for m in frames:
        by_sender[(m.get_srcSystem(), m.get_srcComponent())].append(m.get_seq())
    for sender, seqs in by_sender.items():
        gaps = [(a, b) for a, b in itertools.pairwise(seqs) if (b - a) % 256 != 1]
        assert not gaps, f"sender {sender}: frames missing from the tlog between seq {gaps[:5]}"
    types = {m.get_type() for m in frames}
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "PARAM_VALUE"} - types == {"PARAM_VALUE"}, types


def test_a_command_resent_for_want_of_its_answer_counts_its_confirmation_up(tmp_path: Path) -> None:
    """The vehicle's first two COMMAND_ACKs lost on the way back (a loopback fault proxy): the
    session resends, confirmation 0, 1, 2, and the third answer arrives."""
    tlog = tmp_path / "command.tlog"
    with VehicleProcess(SIM, "--speedup", "1") as vehicle, FaultProxy(vehicle.port, Faults(spare=never)) as proxy:
        session = RealtimeSession(connect(proxy.address), tlog)
        try:
            session.advance(0.3)
            proxy.lose(lambda f: f.msgid == mav.MAVLINK_MSG_ID_COMMAND_ACK, count=2)
            guided = (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mav.COPTER_MODE_GUIDED)
            ack = session.command(mav.MAV_CMD_DO_SET_MODE, *guided)
        finally:
            session.close()
    assert ack.command == mav.MAV_CMD_DO_SET_MODE and ack.result == mav.MAV_RESULT_ACCEPTED, ack
    sent = [m for m in _logged(tlog) if m.get_type() == "COMMAND_LONG" and m.command == mav.MAV_CMD_DO_SET_MODE]
    assert [m.confirmation for m in sent] == [0, 1, 2], sent
