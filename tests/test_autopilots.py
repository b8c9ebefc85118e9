"""Whole ``icsrl fly`` missions against the real autopilots: ArduCopter SITL and PX4 SITL with its
SIH quadrotor, the same binaries a user runs (icsrl_mav/sitl.py finds them: ``ICSRL_ARDUCOPTER_SITL``
/ ``ICSRL_PX4_SITL``, or the bundles in ``ICSRL_SITL_BUNDLES``, unpacked into a cache once).

Every mission is the ``ics`` policy with ``--threats sim:SEED`` (the scenario's hostiles and
referee in the fly process; the autopilot flies the vehicle), at a simulator speed-up that keeps
it near a minute of wall time. Each checks the exit code against the outcome and replays the
tlog with the same ``--threats sim:SEED``: every decision must come out bit for bit, and the
outcome as flown. What a mission's outcome is depends on the autopilot's flight, which differs
in its last bits between machines, so the tests accept any outcome but a link or argument exit.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from gcs_station import MavproxyStation, assert_sees_the_mission  # tests/gcs_station.py
from pymavlink import mavutil

from icsrl_mav import sitl
from icsrl_mav.link import autopilot
from icsrl_mav.runtime import open_session

FLY = [sys.executable, "-m", "icsrl_mav", "fly", "--method", "ics"]
REPLAY = [sys.executable, "-m", "icsrl_mav", "replay"]
EXIT_OF = {"success": 0, "shot_down": 1, "out_of_area": 1, "timeout": 1}
MISSION_WALL_S = 240
"""A whole mission's wall-time limit (they take about 60-75 s here at speed-up 5)."""
SPEEDUP = 5.0


def _build(find: object) -> sitl.Build:
    build = find()  # type: ignore[operator]
    if isinstance(build, sitl.Missing):
        pytest.skip(build.reason)
    return build


@pytest.fixture(scope="module")
def arducopter_build() -> sitl.Build:
    return _build(sitl.find_arducopter)


@pytest.fixture(scope="module")
def px4_build() -> sitl.Build:
    return _build(sitl.find_px4)


@pytest.fixture
def arducopter(arducopter_build: sitl.Build, tmp_path: Path) -> Iterator[sitl.ArduCopterSitl]:
    with sitl.ArduCopterSitl(arducopter_build, speedup=SPEEDUP, run_dir=tmp_path / "arducopter") as vehicle:
        yield vehicle


ULOG_TOPICS = {
    "vehicle_local_position": 100,
    "vehicle_attitude": 100,
    "vehicle_global_position": 200,
    "home_position": 1000,
    "vehicle_status": 200,
    "trajectory_setpoint": 200,
}
"""What PX4's logger writes (topic -> interval in ms): what ``icsrl replay`` reads of a ULog, about
1 MB for a mission instead of PX4's default 20-90 MB."""


@pytest.fixture(scope="module")
def px4(px4_build: sitl.Build, tmp_path_factory: pytest.TempPathFactory) -> Iterator[sitl.Px4Sih]:
    """One PX4 instance for the module: its missions fly one after another on it, as a user's do.
    Its logger writes a small ULog of each flight, armed to disarmed."""
    run_dir = tmp_path_factory.mktemp("px4")
    with sitl.Px4Sih(px4_build, speedup=SPEEDUP, run_dir=run_dir, log_topics=ULOG_TOPICS) as vehicle:
        yield vehicle


def _fly(address: str, out: Path, *args: str, vehicle: sitl._Instance) -> tuple[dict, str]:
    """``icsrl fly`` a whole mission; its summary and what it printed. Checks exit code = outcome."""
    out.mkdir(parents=True)
    started = time.monotonic()
    done = subprocess.run(
        [*FLY, "--connect", address, "--log", str(out), "--json", str(out / "summary.json"), *args],
        capture_output=True,
        text=True,
        timeout=MISSION_WALL_S,
    )
    wall_s = time.monotonic() - started
    said = done.stdout + done.stderr
    assert "Traceback" not in said, said[-3000:]
    assert done.returncode in (0, 1), (
        f"exit {done.returncode}:\n{said[-3000:]}\n--- autopilot:\n{vehicle.output()[-2000:]}"
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["exit_code"] == done.returncode == EXIT_OF[summary["outcome"]], summary
    assert summary["decisions"] > 100 and summary["link_drops"] == 0, summary
    print(f"{address}: {summary['outcome']} after {summary['mission_time_s']} s, {summary['decisions']} decisions, "
          f"{summary['exposure_events']} exposures, {wall_s:.1f} s wall")  # fmt: skip
    return summary, said


def _replays_bit_for_bit(out: Path, threats: str, summary: dict) -> None:
    """The tlog of a mission replayed with the same referee: every decision bit for bit, the outcome as flown."""
    done = subprocess.run(
        [*REPLAY, str(out / "flight.tlog"), "--threats", threats, "--json", str(out / "replay.json")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    replay = json.loads((out / "replay.json").read_text())
    assert replay["decisions"] == summary["decisions"] and replay["matched"] == replay["decisions"], replay["flight"]
    assert replay["outcome"] == summary["outcome"]
    assert replay["exposure_events"] == summary["exposure_events"]


@pytest.mark.parametrize("scenario", ["static", "contested"])
def test_arducopter_sitl_flies_a_whole_ics_mission_and_its_tlog_replays_bit_for_bit(
    arducopter: sitl.ArduCopterSitl, tmp_path: Path, scenario: str
) -> None:
    out = tmp_path / "flight"
    summary, _ = _fly(arducopter.address, out, "--scenario", scenario, "--threats", "sim:4711", vehicle=arducopter)
    assert not summary["lockstep"] and 0.0 < summary["scale"] < 1.0, summary  # flown scaled, in real time
    _replays_bit_for_bit(out, "sim:4711", summary)


def test_arducopter_sitl_through_a_lossy_link_flies_on_and_never_ends_with_a_link_or_argument_exit(
    arducopter: sitl.ArduCopterSitl, tmp_path: Path
) -> None:
    """5% of the frames lost both ways, 1% duplicated, 1% reordered (tests/faultproxy.py)."""
    from faultproxy import FaultProxy, Faults  # tests/faultproxy.py

    port = int(arducopter.address.rsplit(":", 1)[1])
    with FaultProxy(port, Faults(loss=0.05, duplicate=0.01, reorder=0.01), seed=3) as proxy:
        summary, _ = _fly(proxy.address, tmp_path / "flight", "--scenario", "static", "--threats", "sim:4711",
                          vehicle=arducopter)  # fmt: skip
    assert proxy.stats.dropped > 200, proxy.stats
    print(f"5% loss: {summary['outcome']}, {proxy.stats}")


def test_the_guard_knows_both_autopilots_for_simulators_without_waiting_for_absent_parameters(
    arducopter: sitl.ArduCopterSitl, px4: sitl.Px4Sih
) -> None:
    for vehicle in (arducopter, px4):
        session = open_session(vehicle.address)  # allow_real_vehicle=False: raises if not recognised
        try:
            started = time.monotonic()
            found = session.first_param(autopilot.SIM_PARAMS, autopilot.SIM_GUARD_S)
            print(f"{vehicle.kind}: {found} answered in {time.monotonic() - started:.3f} s")
        finally:
            session.close()
        assert found == ("SIM_SPEEDUP" if vehicle.kind == "arducopter" else "SIH_VEHICLE_TYPE")


def _px4_param(px4: sitl.Px4Sih, name: str) -> tuple[float, int]:
    """A parameter of the PX4 instance read over its offboard link (no fly running): value, type."""
    conn = mavutil.mavlink_connection(px4.address, source_system=254)
    try:
        conn.wait_heartbeat(timeout=10)
        for _ in range(5):
            conn.mav.param_request_read_send(conn.target_system, conn.target_component, name.encode(), -1)
            msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
            if msg is not None and msg.param_id == name:
                import struct

                raw = struct.pack("<f", msg.param_value)
                value = struct.unpack("<i", raw)[0] if msg.param_type == 6 else msg.param_value
                return float(value), int(msg.param_type)
    finally:
        conn.close()
    raise AssertionError(f"PX4 did not answer for {name}")


@pytest.fixture(scope="module")
def px4_flights(px4: sitl.Px4Sih, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The two PX4 missions' log folders (each with its summary), flown by the test below."""
    return {"root": tmp_path_factory.mktemp("px4-flights")}


def test_px4_sih_flies_two_ics_missions_in_a_row_the_second_after_a_land(
    px4: sitl.Px4Sih, px4_flights: dict[str, Path]
) -> None:
    """Contested first, ending in LAND with an INT32 parameter set for the flight and restored; then a
    static mission on the same instance, from where the first one landed."""
    tmp_path = px4_flights["root"]
    before, kind = _px4_param(px4, "COM_OBL_RC_ACT")
    assert kind == 6, "COM_OBL_RC_ACT is INT32 on PX4"
    new = 1.0 if before != 1.0 else 2.0
    first, said = _fly(
        px4.address,
        tmp_path / "first",
        "--scenario",
        "contested",
        "--threats",
        "sim:7",
        "--on-exit",
        "land",
        "--set-params",
        f"COM_OBL_RC_ACT={new:g}",
        vehicle=px4,
    )
    assert f"fly: set COM_OBL_RC_ACT = {new:g}" in said and f"fly: restored COM_OBL_RC_ACT = {before:g}" in said, said
    assert "PX4 in OFFBOARD" in said and "vehicle left in LAND" in said
    _replays_bit_for_bit(tmp_path / "first", "sim:7", first)
    assert _px4_param(px4, "COM_OBL_RC_ACT") == (before, 6)

    with MavproxyStation(tmp_path) as gcs:  # watched from MAVProxy (--gcs): hostiles and decisions
        second, said = _fly(
            px4.address, tmp_path / "second", "--scenario", "static", "--threats", "sim:7", "--gcs", gcs.address,
            vehicle=px4,
        )  # fmt: skip
        gcs.ask_what_it_sees()
        time.sleep(3.0)
        # ADSB contacts only where the sensor saw a hostile (whether it does depends on the path
        # flown); the station lists them if and only if the mission's decisions saw one.
        decisions = (tmp_path / "second" / "decisions.jsonl").read_text().splitlines()
        saw = any(json.loads(line)["hostiles"] for line in decisions)
        assert_sees_the_mission(gcs.output(), hostiles=saw)
    assert "took off to 50 m" in said and "PX4 in OFFBOARD" in said, said
    # it flew its own mission from where it stood, not a finished one: the target was not at hand
    assert second["mission_time_s"] > 60 and second["decisions"] > 60, second
    _replays_bit_for_bit(tmp_path / "second", "sim:7", second)
    px4_flights["first"], px4_flights["second"] = tmp_path / "first", tmp_path / "second"


def _first_flight_ulog(px4: sitl.Px4Sih, px4_flights: dict[str, Path]) -> tuple[Path, Path]:
    """The ULog PX4 wrote of the first mission (closed when it disarmed after its LAND) and the
    mission's log folder."""
    if "first" not in px4_flights:
        pytest.skip("the PX4 missions were not flown (test_px4_sih_flies_two_ics_missions_in_a_row... failed)")
    logs = px4.logs()
    assert logs, f"PX4 wrote no ULog:\n{px4.output()[-2000:]}"
    return logs[0], px4_flights["first"]


def _replay_json(*args: str) -> tuple[int, dict | None, str]:
    out = Path(args[0]).with_suffix(".replay.json")
    done = subprocess.run([*REPLAY, *args, "--json", str(out)], capture_output=True, text=True, timeout=120)
    return done.returncode, json.loads(out.read_text()) if out.is_file() else None, done.stdout + done.stderr


def test_a_px4_ulog_replays_with_the_decisions_re_run_and_the_outcome_as_flown(
    px4: sitl.Px4Sih, px4_flights: dict[str, Path], tmp_path: Path
) -> None:
    ulog, flight = _first_flight_ulog(px4, px4_flights)
    copy = tmp_path / "flight.ulg"
    copy.write_bytes(ulog.read_bytes())
    summary = json.loads((flight / "summary.json").read_text())
    decisions = str(flight / "decisions.jsonl")  # a ULog carries no fly header: the method is named
    code, replay, said = _replay_json(
        str(copy), "--method", "ics", "--decisions", decisions, "--threats", "sim:7", "--scenario", "contested"
    )
    assert code == 0 and replay is not None, said
    print(f"ULog {ulog.stat().st_size} bytes: {replay['frames']} frames, {replay['matched']} of {replay['decisions']} "
          f"bit for bit, {replay['close']} close, outcome {replay['outcome']}")  # fmt: skip
    assert replay["decisions"] == summary["decisions"], replay
    assert replay["outcome"] == summary["outcome"], (replay["outcome"], summary["outcome"])
    # PX4 logs other samples of its state than it streams: most decisions come out close, not all exact
    assert replay["close"] >= 0.5 * replay["decisions"], replay["command_error"]
    assert "OFFBOARD" in said and "LAND" in said, said  # the modes, from vehicle_status


def test_a_cut_px4_ulog_is_replayed_to_the_damage_and_named_by_byte_offset(
    px4: sitl.Px4Sih, px4_flights: dict[str, Path], tmp_path: Path
) -> None:
    ulog, _ = _first_flight_ulog(px4, px4_flights)
    data = ulog.read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[: len(data) * 2 // 3 + 1])
    code, replay, said = _replay_json(str(cut))
    assert code == 2 and "truncated" in said and "at byte" in said, said
    assert replay is not None and replay["truncated_at_byte"] is not None and replay["frames"] > 1000, replay
    not_a_log = tmp_path / "random.ulg"
    not_a_log.write_bytes(bytes(range(256)) * 8)
    code, _, said = _replay_json(str(not_a_log))
    assert code == 2 and "Traceback" not in said and "not a" in said, said
