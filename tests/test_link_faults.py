"""``icsrl fly`` keeps flying through an ordinary bad link, and fails safe when it is gone.

Every mission flies ``ics`` on a lockstep sim_vehicle (``static``, the vehicle's own hostiles and
referee) through :class:`~faultproxy.FaultProxy` (tests/faultproxy.py): real sockets on
127.0.0.1, free ports, frames lost, duplicated, delayed and reordered by a seeded RNG, links cut
and reset. The faults start once the session is open (the connection and the real-vehicle guard
are not what these tests are about). Waits are in vehicle time (the mission's own caps) or on
the process's output, with wall-clock caps.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from faultproxy import FaultProxy, Faults, UdpFaultProxy, named_value, split_frames  # tests/faultproxy.py
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.link.lockstep import LockstepClient
from icsrl_mav.link.mavlink import connect
from icsrl_mav.link.telemetry import Telemetry
from icsrl_mav.methods import get_method
from icsrl_mav.pipeline import DecisionPipeline, MissionState, OwnState, PipelineConfig
from icsrl_mav.runtime import (
    EXIT_BAD_ARGS,
    EXIT_LINK_LOST,
    EXIT_SUCCESS,
    MissionOptions,
    MissionResult,
    fly_mission,
    open_session,
)
from icsrl_mav.scenario import ScenarioConfig, get_scenario
from sim_vehicle.config import VehicleConfig
from sim_vehicle.testing import SimThread, VehicleProcess, stop_process

CONFIG = get_scenario("static")
LOSS = 0.05
LOSS_SEEDS_DEFAULT = (1, 2, 3)
LOSS_SEEDS_FULL = tuple(range(20))
SUCCESS_RATE_TOLERANCE = 0.05
"""5% frame loss may change the success rate by at most this much (issue 22: within 5 points)."""
FLY = [sys.executable, "-m", "icsrl_mav", "fly"]
SIM = [sys.executable, "-m", "sim_vehicle"]
WALL_CAP_S = 180.0
MISSION_SEED = 0
"""A mission the shipped ``ics`` policy flies to success on a clean link (of seeds 0-7, all but 2
succeed with the policy shipped on 2026-12-25); the tests that need a whole mission fly it. Not 1:
there the mission with one lost ``ep_t_s`` frame ends a step before the clean one. Traced: the
decision whose report was lost waits ``EPISODE_WAIT_S`` (0.3 s) for it, the vehicle flies the
old plan that much longer, and the two flights stay ~2 m apart from then on (the same commands,
the same episode times); on seed 1 a decision near a boundary of the action grid parts at 131 s and the mission ends
a step early, on seed 0 at 211 s with the same end."""


@dataclass
class Flight:
    """One mission through the proxy: its result, what fly said, the proxy's counts."""

    result: MissionResult
    said: list[str] = field(default_factory=list)
    proxy: FaultProxy | None = None
    vehicle_after: dict[str, float] = field(default_factory=dict)


def fly_through(
    seed: int,
    faults: Faults | None = None,
    *,
    prepare: Callable[[FaultProxy], None] | None = None,
    on_say: Callable[[str, FaultProxy], None] | None = None,
    link_lost_s: float = 10.0,
    check_hold: bool = False,
    config: ScenarioConfig = CONFIG,
) -> Flight:
    """Fly seeded ``ics`` on a lockstep vehicle through a fault proxy (faults from the session on)."""
    vehicle = VehicleConfig(scenario=config, seed=seed)
    options = MissionOptions(config, progress=True, link_lost_s=link_lost_s)
    method = get_method("ics").builder()(config, seed)
    with SimThread(vehicle, lockstep=True) as sim, FaultProxy(sim.port, seed=seed) as proxy:
        session = open_session(proxy.address)
        flight = Flight(MissionResult(), proxy=proxy)

        def say(text: str) -> None:
            flight.said.append(text)
            if on_say is not None:
                on_say(text, proxy)

        try:
            proxy.faults = faults or Faults()
            if prepare is not None:
                prepare(proxy)
            flight.result = fly_mission(session, method, options, say=say)
        finally:
            session.close()
        if check_hold:
            flight.vehicle_after = _hold_check(sim.address)
    return flight


def _hold_check(address: str) -> dict[str, float]:
    """Step the vehicle on its own (no ground station) and report how it holds."""
    client = LockstepClient(connect(address))
    try:
        stopped_after = client.step_until(
            lambda m: math.hypot(m["LOCAL_POSITION_NED"].vx, m["LOCAL_POSITION_NED"].vy) < 0.2,
            limit_s=10.0,
            step_s=0.5,
        )
        client.step(4, 0.5)  # then it stays
        lp, hb = client.latest["LOCAL_POSITION_NED"], client.latest["HEARTBEAT"]
        return {
            "stopped_after_s": math.inf if stopped_after is None else stopped_after,
            "speed_m_s": math.hypot(lp.vx, lp.vy),
            "alt_m": -lp.z,
            "armed": float(bool(hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)),
            "mode": float(hb.custom_mode),
        }
    finally:
        client.close()


def _scan_times(result: MissionResult) -> list[float]:
    return [float(r.x.t_s[0]) for r in result.records]


def _strictly_increasing(values: list[float]) -> bool:
    return all(b > a for a, b in itertools.pairwise(values))


# --- the proxy itself ---------------------------------------------------------------------------
def test_the_proxy_cuts_streams_into_whole_frames() -> None:
    enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = [
        mav.MAVLink_named_value_float_message(1000, b"ep_t_s", 3.0).pack(enc),
        mav.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(enc),
    ]
    stream = bytearray(b"\x00\x01" + b"".join(frames) + frames[0][:7])  # junk first, a partial frame last
    assert split_frames(stream) == frames
    assert bytes(stream) == frames[0][:7]  # the partial frame waits for its rest
    stream += frames[0][7:]
    assert split_frames(stream) == [frames[0]] and not stream


# --- the decision clock and the episode time (no sockets) ------------------------------------------
_VEHICLE = mav.MAVLink(None, srcSystem=1, srcComponent=1)


def _frames(*msgs: mav.MAVLink_message, seq: int | None = None) -> list[mav.MAVLink_message]:
    """The messages as received from system 1, numbered on (from ``seq`` if given, as a link would)."""
    if seq is not None:
        _VEHICLE.seq = seq
    out = []
    for m in msgs:
        out.append(mav.MAVLink(None).decode(bytearray(m.pack(_VEHICLE))))
        _VEHICLE.seq = (_VEHICLE.seq + 1) % 256
    return out


def test_the_decision_clock_is_the_newest_own_fix() -> None:
    tel = Telemetry(check_sequence=True)
    for msg in _frames(
        mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, 4, 3),
        mav.MAVLink_local_position_ned_message(10_000, 1.0, 2.0, -50.0, 3.0, 4.0, 0.0),
        mav.MAVLink_attitude_message(10_045, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0),  # PX4: 45 ms after the fix
        seq=250,
    ):
        tel.update(msg)
    assert tel.t_s == 10.045 and tel.fix_t_s == 10.0  # the ATTITUDE does not fire the step at 10.04 s
    pipeline = DecisionPipeline(PipelineConfig(CONFIG), get_method("straight").builder()(CONFIG, 0))
    pipeline.start(9.045)
    pipeline.last_step = 0  # step 0 decided at 9.045 s; step 1 falls at 10.045 s
    assert pipeline.step_at(tel.fix_t_s) is None and pipeline.step_at(tel.t_s) == 1
    for msg in _frames(
        mav.MAVLink_local_position_ned_message(9_900, 9.0, 9.0, -50.0, 0.0, 0.0, 0.0),  # an older fix
        mav.MAVLink_local_position_ned_message(10_000, 1.0, 2.0, -50.0, 3.0, 4.0, 0.0),  # the same again
    ):
        tel.update(msg)
    assert tel.own is not None and (tel.own.t_s, tel.own.north_m, tel.own.yaw_rad) == (10.0, 1.0, 0.5)
    assert tel.out_of_order == 0  # numbered on: judged by their times, not their sequence


def test_duplicated_and_reordered_frames_are_known_by_their_sequence_number() -> None:
    tel = Telemetry(check_sequence=True)
    hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3)
    ep = [mav.MAVLink_named_value_float_message(1000 * k, b"ep_t_s", float(k)) for k in range(4)]
    first, e1, e2, e3 = _frames(hb, *ep[1:], seq=254)  # sequence numbers 254, 255, 0, 1 (wrapping)
    for msg in (first, e1, e2, e1, e3, e2):  # e1 late (reordered), e2 again (duplicated)
        tel.update(msg)
    assert tel.scenario["ep_t_s"] == 3.0 and tel.out_of_order == 2
    tel.forget_sequences()  # a new link: its numbering starts anew
    (restarted,) = _frames(ep[0], seq=0)
    tel.update(restarted)
    assert tel.scenario["ep_t_s"] == 0.0
    unnumbered = [_frames(m, seq=7)[0] for m in ep * 10]  # a sender that never moves its sequence
    for msg in unnumbered:
        tel.update(msg)
    assert tel.scenario["ep_t_s"] == 3.0 and tel.out_of_order == 2 + 32


def test_the_episode_time_is_carried_on_the_decision_steps_where_its_report_lags() -> None:
    pipeline = DecisionPipeline(PipelineConfig(CONFIG), get_method("straight").builder()(CONFIG, 0))
    pipeline.start(100.0)
    own = OwnState(100.0, 0.0, 0.0, 20.0, 0.0)
    seen = []
    # reported at decision steps 0, 1 (lost), 2, 5 (a 3 s gap, the report stale), 6 (late), 7 (caught up)
    for step, reported in [(0, 40.0), (1, 40.0), (2, 42.0), (5, 42.0), (6, 44.0), (7, 47.0)]:
        t_s = 100.0 + step * CONFIG.dt_s
        record = pipeline.decide(t_s, dataclasses.replace(own, t_s=t_s), [], MissionState(1e4, 0.0, reported))
        seen.append((float(record.x.t_s[0]), record.episode_carried_s))
    assert seen == [(40.0, 0.0), (41.0, 1.0), (42.0, 0.0), (45.0, 3.0), (46.0, 2.0), (47.0, 0.0)]
    assert pipeline.episode_advanced(47.5) and not pipeline.episode_advanced(47.0)


# --- lost, duplicated, reordered, late frames ------------------------------------------------------
def test_one_lost_ep_t_s_frame_no_longer_ends_a_mission() -> None:
    def lose_one(proxy: FaultProxy) -> None:
        proxy.lose(named_value("ep_t_s"), count=1, skip=30)  # one, 30 s into the episode

    lossy = fly_through(MISSION_SEED, prepare=lose_one)
    clean = fly_through(MISSION_SEED)
    assert lossy.proxy is not None and lossy.proxy.stats.lost_by_match == 1
    assert lossy.result.exit_code == clean.result.exit_code == EXIT_SUCCESS, (lossy.result.summary(), lossy.said)
    carried = [r.episode_carried_s for r in lossy.result.records if r.episode_carried_s]
    assert carried == [1.0], f"episode time carried at {carried} (expected once, by one step)"
    assert _strictly_increasing(_scan_times(lossy.result))
    assert _scan_times(lossy.result) == _scan_times(clean.result)  # the carried time is the lost one


def _loss_runs(seeds: tuple[int, ...]) -> tuple[list[Flight], list[Flight]]:
    faults = Faults(loss=LOSS, duplicate=0.01, reorder=0.01)
    return [fly_through(s, faults) for s in seeds], [fly_through(s) for s in seeds]


def _check_loss(seeds: tuple[int, ...]) -> None:
    t0 = time.perf_counter()
    lossy, clean = _loss_runs(seeds)
    wall_s = time.perf_counter() - t0
    for seed, flight in zip(seeds, lossy, strict=True):
        r = flight.result
        assert r.exit_code != EXIT_BAD_ARGS and r.outcome in ("success", "shot_down", "timeout", "out_of_area"), (
            f"seed {seed}: {r.summary()}"
        )
        assert _strictly_increasing(_scan_times(r)), f"seed {seed}: a scan time repeated"
        assert flight.proxy is not None and flight.proxy.stats.dropped > 100, flight.proxy.stats
    ok_lossy = sum(f.result.exit_code == EXIT_SUCCESS for f in lossy) / len(seeds)
    ok_clean = sum(f.result.exit_code == EXIT_SUCCESS for f in clean) / len(seeds)
    # A handful of missions cannot resolve 5 points: allow one mission's worth there.
    tolerance = max(SUCCESS_RATE_TOLERANCE, 1.0 / len(seeds))
    assert abs(ok_lossy - ok_clean) <= tolerance + 1e-9, (
        f"success {ok_lossy:.0%} with {LOSS:.0%} frame loss against {ok_clean:.0%} without over {len(seeds)} "
        f"missions (limit {tolerance:.0%}); outcomes {[f.result.outcome for f in lossy]} vs "
        f"{[f.result.outcome for f in clean]} ({wall_s:.0f} s wall)"
    )


def test_ics_missions_with_five_percent_frame_loss_succeed_as_often_and_never_exit_2() -> None:
    _check_loss(LOSS_SEEDS_DEFAULT)


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_twenty_ics_missions_with_five_percent_frame_loss_succeed_within_five_points() -> None:
    _check_loss(LOSS_SEEDS_FULL)


def test_late_and_reordered_frames_keep_a_mission_flying() -> None:
    """Delays, jitter, reordering and duplicates: the mission flies to a scenario outcome. Which one
    is not fixed: the delays are wall time, so which frames a lockstep step's answer overtakes
    depends on the machine's load."""
    faults = Faults(delay_s=0.002, jitter_s=0.02, reorder=0.05, reorder_s=0.03, duplicate=0.05)
    flight = fly_through(MISSION_SEED, faults)
    r = flight.result
    assert r.exit_code != EXIT_BAD_ARGS and r.outcome in ("success", "shot_down", "timeout", "out_of_area"), (
        r.summary(),
        flight.said[-5:],
    )
    assert r.mission_time_s > 100.0, r.summary()  # flown, not ended at the start
    assert _strictly_increasing(_scan_times(r))
    assert flight.proxy is not None and flight.proxy.stats.delayed > 1000, flight.proxy.stats


@pytest.mark.slow
def test_a_real_time_mission_with_five_percent_frame_loss_flies_on_the_fix_clock() -> None:
    with VehicleProcess(SIM, "--speedup", "8", "--seed", "2") as vehicle, FaultProxy(vehicle.port, seed=2) as proxy:
        session = open_session(proxy.address)
        try:
            proxy.faults = Faults(loss=LOSS, duplicate=0.01, reorder=0.01)
            method = get_method("ics").builder()(CONFIG, 2)
            said: list[str] = []
            r = fly_mission(session, method, MissionOptions(CONFIG, progress=False), say=said.append)
        finally:
            session.close()
    assert not session.lockstep and proxy.stats.dropped > 100, proxy.stats
    assert r.exit_code != EXIT_BAD_ARGS and r.outcome in ("success", "shot_down", "timeout", "out_of_area"), (
        r.summary(),
        said[-5:],
    )
    assert r.decisions > 50 and _strictly_increasing(_scan_times(r)), r.summary()
    assert _strictly_increasing([rec.t_s for rec in r.records])
    assert all(not rej["reason"].startswith("from the future") for rec in r.records for rej in rec.rejected)


def test_over_udp_frame_loss_and_a_three_second_cut_keep_a_real_time_mission_flying() -> None:
    with (
        UdpFaultProxy(seed=2) as proxy,
        VehicleProcess(SIM, "--speedup", "8", "--seed", "2", "--out", f"udpout:127.0.0.1:{proxy.vehicle_port}"),
    ):
        session = open_session(proxy.address)
        said: list[str] = []

        def say(text: str) -> None:
            said.append(text)
            if text.startswith("fly: t=") and not proxy.stats.resets and "cut" not in said:
                said.append("cut")
                proxy.cut(3.0)

        try:
            proxy.faults = Faults(loss=LOSS, duplicate=0.01, reorder=0.01)
            method = get_method("ics").builder()(CONFIG, 2)
            r = fly_mission(session, method, MissionOptions(CONFIG), say=say)
        finally:
            session.close()
    assert proxy.stats.dropped > 100 and "cut" in said, proxy.stats
    assert r.link_drops >= 1 and any("resuming" in s for s in said), (r.summary(), said[-8:])
    assert r.exit_code != EXIT_BAD_ARGS and r.outcome in ("success", "shot_down", "timeout", "out_of_area"), (
        r.summary(),
        said[-5:],
    )
    assert r.decisions > 50 and _strictly_increasing(_scan_times(r)), r.summary()


# --- cuts and resets ------------------------------------------------------------------------------
def _cut_at_first_progress(duration_s: float) -> Callable[[str, FaultProxy], None]:
    def on_say(text: str, proxy: FaultProxy) -> None:
        if text.startswith("fly: t=") and proxy.accepted == 1 and not proxy.cutting and not proxy.stats.resets:
            proxy.cut(duration_s)

    return on_say


def test_a_three_second_cut_resumes_the_mission() -> None:
    t0 = time.perf_counter()
    flight = fly_through(MISSION_SEED, on_say=_cut_at_first_progress(3.0))
    r = flight.result
    assert flight.proxy is not None
    assert r.link_drops == 1 and flight.proxy.accepted == 2, (r.summary(), flight.proxy.stats)
    assert any("setpoint stream stopped" in s for s in flight.said), flight.said
    resumed = [s for s in flight.said if "resuming" in s]
    assert resumed and float(resumed[0].split("after ")[1].split(" s")[0]) >= 3.0, resumed
    assert r.exit_code == EXIT_SUCCESS, (r.summary(), flight.said[-5:])
    assert _strictly_increasing(_scan_times(r))
    assert time.perf_counter() - t0 < WALL_CAP_S


def test_a_permanent_cut_ends_with_exit_3_and_the_vehicle_holding() -> None:
    flight = fly_through(MISSION_SEED, on_say=_cut_at_first_progress(math.inf), link_lost_s=2.0, check_hold=True)
    r = flight.result
    assert r.exit_code == EXIT_LINK_LOST and r.outcome == "link_lost", r.summary()
    after = flight.vehicle_after
    assert after["armed"] and after["alt_m"] > 10.0, after
    assert after["stopped_after_s"] <= 5.0 and after["speed_m_s"] < 0.2, f"not holding: {after}"
    assert after["mode"] == mav.COPTER_MODE_GUIDED, after  # held by its own setpoint timeout


def test_a_port_that_accepts_then_resets_is_a_lost_link_without_a_traceback() -> None:
    with SimThread(VehicleConfig(scenario=CONFIG), lockstep=True) as sim, FaultProxy(sim.port) as proxy:
        proxy.cut(math.inf)
        done = subprocess.run(
            [*FLY, "--connect", proxy.address, "--method", "ics"], capture_output=True, text=True, timeout=60
        )
    assert done.returncode == EXIT_LINK_LOST, done.stdout + done.stderr
    assert "Traceback" not in done.stderr and "Error" not in done.stderr.replace("error:", ""), done.stderr
    assert proxy.stats.resets >= 1 and "connection" in done.stderr, done.stderr


def test_a_reset_mid_mission_reconnects_without_a_traceback(tmp_path: Path) -> None:
    with VehicleProcess(SIM, "--lockstep", "--seed", str(MISSION_SEED)) as vehicle, FaultProxy(vehicle.port) as proxy:
        proc = subprocess.Popen(
            [*FLY, "--connect", proxy.address, "--method", "ics", "--json", str(tmp_path / "s.json")],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            assert proc.stdout is not None
            seen, deadline = [], time.monotonic() + WALL_CAP_S
            while time.monotonic() < deadline and not any("fly: t=" in s for s in seen):
                line = proc.stdout.readline()
                if not line:
                    break
                seen.append(line)
            proxy.reset()
            out, err = proc.communicate(timeout=WALL_CAP_S)
        finally:
            stop_process(proc)
    out = "".join(seen) + out
    assert proc.returncode == EXIT_SUCCESS, out + err
    assert "Traceback" not in err and "resuming" in out, out + err
    assert proxy.accepted >= 2 and proxy.stats.resets >= 1, proxy.stats
