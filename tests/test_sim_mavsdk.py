"""MAVSDK flies the vehicle: the native ``mavsdk`` 4.x binding (vehicle from ``icsrl sim``) and
``mavsdk-grpc`` with its bundled ``mavsdk_server``.

MAVSDK shows no vehicle clock, so a second, pymavlink, connection to the vehicle follows its
``time_boot_ms`` (:class:`ClockWatcher`) and every wait has its limit in vehicle seconds on that
clock, with a wall-clock cap only for a vehicle that stopped. ``mavsdk_server`` binds gRPC port 0
and the test reads the port it reports.
"""

from __future__ import annotations

import asyncio
import importlib.util
import math
import queue
import re
import shutil
import subprocess
import sys
import threading
from collections.abc import AsyncGenerator, Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TypeVar

import pytest

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")

from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.offboard import VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode  # noqa: E402

from icsrl_mav.link.clock import VehicleClock  # noqa: E402
from icsrl_mav.link.mavlink import connect  # noqa: E402
from sim_vehicle.testing import VehicleProcess, stop_process  # noqa: E402

SPEEDUP = 5.0
HOME = (47.397742, 8.545594, 488.0)
TAKEOFF_ALT_M = 10.0
VN_M_S, VE_M_S = 4.0, 3.0
OFFBOARD_LEG_M = 20.0
"""Distance flown under the offboard velocity command before its bearing is checked."""
WALL_CAP_S = 60.0
"""Safety cap on one wait (the vehicle stopped sending); the limits themselves are vehicle time."""
CLOCK_POLL_WALL_S = 0.05
ICSRL = shutil.which("icsrl", path=str(Path(sys.executable).parent))
T = TypeVar("T")
HAS_MAVSDK_GRPC = importlib.util.find_spec("mavsdk_grpc") is not None  # ships its own mavsdk_server
GRPC_PORT_LINE = re.compile(r"Server set to listen on [^:\s]+:(\d+)")


class ClockWatcher:
    """The vehicle's time, followed on a connection of its own in a background thread."""

    def __init__(self, address: str) -> None:
        self.conn = connect(address)
        self.clock = VehicleClock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._follow, name="clock-watcher", daemon=True)

    def _follow(self) -> None:
        while not self._stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.2)
            if msg is not None:
                self.clock.update(msg)

    @property
    def t_s(self) -> float:
        return self.clock.t_s

    def __enter__(self) -> ClockWatcher:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.conn.close()


async def vehicle_seconds_pass(clock: ClockWatcher, vehicle_s: float) -> None:
    end_s = clock.t_s + vehicle_s
    while clock.t_s < end_s:
        await asyncio.sleep(CLOCK_POLL_WALL_S)  # polls the vehicle clock; the wait itself is vehicle time


async def first(
    stream: AsyncGenerator[T, None], done: Callable[[T], bool], clock: ClockWatcher, vehicle_s: float, what: str
) -> T:
    """The first item of ``stream`` with ``done(item)``, within ``vehicle_s`` of vehicle time."""
    last: list[T] = []

    async def scan() -> T:
        async for item in stream:
            last[:] = [item]
            if done(item):
                return item
        raise AssertionError(f"{what}: stream ended")

    scanning = asyncio.ensure_future(scan())
    deadline = asyncio.ensure_future(vehicle_seconds_pass(clock, vehicle_s))
    try:
        finished, _ = await asyncio.wait({scanning, deadline}, timeout=WALL_CAP_S, return_when=asyncio.FIRST_COMPLETED)
        if scanning in finished:
            return scanning.result()
        if deadline in finished:
            raise AssertionError(f"{what}: not within {vehicle_s} s of vehicle time; last value {last}")
        raise AssertionError(f"{what}: wall-clock cap {WALL_CAP_S} s reached at vehicle time {clock.t_s} s")
    finally:
        for task in (scanning, deadline):
            task.cancel()
        await asyncio.gather(scanning, deadline, return_exceptions=True)
        await stream.aclose()


async def fly(address: str, clock: ClockWatcher) -> None:
    config = mavsdk_asyncio.Configuration.create_with_component_type(mavsdk_asyncio.ComponentType.GROUND_STATION)
    async with mavsdk_asyncio.Mavsdk(config) as sdk:
        await sdk.add_any_connection(address)
        system = await sdk.first_autopilot(timeout_s=15.0)
        assert system is not None, "MAVSDK found no autopilot within 15 s"
        telemetry, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

        health = await first(
            telemetry.subscribe_health(),
            lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable,
            clock,
            vehicle_s=10,
            what="health ready",
        )
        assert health.is_gyrometer_calibration_ok and health.is_accelerometer_calibration_ok, health
        assert health.is_magnetometer_calibration_ok and health.is_local_position_ok, health
        home = await first(telemetry.subscribe_home(), lambda h: True, clock, vehicle_s=5, what="home")
        err = (
            abs(home.latitude_deg - HOME[0]),
            abs(home.longitude_deg - HOME[1]),
            abs(home.absolute_altitude_m - HOME[2]),
        )
        assert err[0] < 1e-6 and err[1] < 1e-6 and err[2] < 0.01, f"home off by {err} (deg, deg, m)"
        pos = await first(telemetry.subscribe_position(), lambda p: True, clock, vehicle_s=5, what="position")
        assert abs(pos.relative_altitude_m) < 0.1, f"on the ground but relative altitude {pos.relative_altitude_m} m"

        await action.arm()
        await first(telemetry.subscribe_armed(), bool, clock, vehicle_s=5, what="armed")
        await action.set_takeoff_altitude(TAKEOFF_ALT_M)
        await action.takeoff()
        await first(
            telemetry.subscribe_position(),
            lambda p: p.relative_altitude_m >= TAKEOFF_ALT_M - 0.5,
            clock,
            vehicle_s=20,
            what=f"climb to {TAKEOFF_ALT_M} m",
        )
        await first(telemetry.subscribe_in_air(), bool, clock, vehicle_s=5, what="in air")

        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await offboard.start()
        await first(
            telemetry.subscribe_flight_mode(),
            lambda m: m == FlightMode.OFFBOARD,
            clock,
            vehicle_s=5,
            what="offboard mode",
        )
        await offboard.set_velocity_ned(VelocityNedYaw(VN_M_S, VE_M_S, 0.0, 0.0))
        start = await first(
            telemetry.subscribe_position_velocity_ned(),
            lambda pv: math.hypot(pv.velocity.north_m_s - VN_M_S, pv.velocity.east_m_s - VE_M_S) < 0.2,
            clock,
            vehicle_s=10,
            what="velocity within 0.2 m/s of the command",
        )
        leg_s = OFFBOARD_LEG_M / math.hypot(VN_M_S, VE_M_S)
        end = await first(
            telemetry.subscribe_position_velocity_ned(),
            lambda pv: (
                math.dist((pv.position.north_m, pv.position.east_m), (start.position.north_m, start.position.east_m))
                >= OFFBOARD_LEG_M
            ),
            clock,
            vehicle_s=2 * leg_s,
            what=f"{OFFBOARD_LEG_M:g} m flown at the commanded velocity ({leg_s:g} s)",
        )
        dn = end.position.north_m - start.position.north_m
        de = end.position.east_m - start.position.east_m
        bearing_err_deg = abs(math.degrees(math.atan2(de, dn) - math.atan2(VE_M_S, VN_M_S)))
        assert bearing_err_deg < 3.0, f"moved at a bearing {bearing_err_deg:.1f} deg off the command (> limit 3 deg)"
        assert abs(end.position.down_m + TAKEOFF_ALT_M) < 1.0, f"altitude drifted: down {end.position.down_m:.2f} m"
        await offboard.stop()

        await action.land()
        await first(telemetry.subscribe_in_air(), lambda a: not a, clock, vehicle_s=20, what="landed")
        await first(telemetry.subscribe_armed(), lambda a: not a, clock, vehicle_s=5, what="disarmed after landing")


@pytest.mark.skipif(ICSRL is None, reason="icsrl console script not installed")
def test_mavsdk_connects_reads_telemetry_arms_takes_off_flies_offboard_velocity_and_lands() -> None:
    home = ",".join(str(x) for x in HOME)
    with (
        VehicleProcess([str(ICSRL), "sim"], "--speedup", str(SPEEDUP), "--home", home) as vehicle,
        ClockWatcher(vehicle.address) as clock,
    ):
        asyncio.run(asyncio.wait_for(fly(f"tcpout://127.0.0.1:{vehicle.port}", clock), 120.0))


@contextmanager
def mavsdk_server(system_address: str) -> Iterator[int]:
    """The bundled ``mavsdk_server`` on gRPC port 0, connected to ``system_address``; yields the port it
    reports (it starts serving gRPC once it has discovered the vehicle)."""
    import mavsdk_grpc

    binary = Path(mavsdk_grpc.__file__).parent / "bin" / "mavsdk_server"
    proc = subprocess.Popen(
        [str(binary), "-p", "0", system_address], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    lines: queue.Queue[str] = queue.Queue()
    output: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        try:
            for line in proc.stdout:
                output.append(line)
                lines.put(line)
        except ValueError:  # stdout closed on exit
            return

    threading.Thread(target=read, name="mavsdk_server-output", daemon=True).start()
    try:
        while True:
            try:
                line = lines.get(timeout=WALL_CAP_S)
            except queue.Empty:
                raise AssertionError(f"mavsdk_server reported no gRPC port; it printed:\n{''.join(output)}") from None
            if found := GRPC_PORT_LINE.search(line):
                break
        yield int(found.group(1))
    finally:
        stop_process(proc)


async def fly_grpc(grpc_port: int, clock: ClockWatcher) -> None:
    from mavsdk_grpc import System

    drone = System(mavsdk_server_address="127.0.0.1", port=grpc_port)  # a server we started: System starts none
    await drone.connect()
    await first(drone.core.connection_state(), lambda s: s.is_connected, clock, vehicle_s=30, what="connected")
    await first(
        drone.telemetry.health(),
        lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable,
        clock,
        vehicle_s=10,
        what="health ready",
    )
    mode = await first(drone.telemetry.flight_mode(), lambda m: True, clock, vehicle_s=5, what="flight mode")
    assert mode.name == "STABILIZED", f"ArduCopter STABILIZE shown by MAVSDK as {mode}"
    await drone.action.arm()
    await drone.action.set_takeoff_altitude(5.0)
    await drone.action.takeoff()
    await first(drone.telemetry.position(), lambda p: p.relative_altitude_m > 4.5, clock, vehicle_s=20, what="climb")
    await drone.action.land()
    await first(drone.telemetry.armed(), lambda a: not a, clock, vehicle_s=20, what="landed and disarmed")


@pytest.mark.skipif(not HAS_MAVSDK_GRPC, reason="mavsdk-grpc not installed")
def test_mavsdk_grpc_server_connects_arms_takes_off_and_lands() -> None:
    with (
        VehicleProcess([sys.executable, "-m", "sim_vehicle"], "--speedup", str(SPEEDUP)) as vehicle,
        ClockWatcher(vehicle.address) as clock,
        mavsdk_server(f"tcpout://127.0.0.1:{vehicle.port}") as grpc_port,
    ):
        asyncio.run(asyncio.wait_for(fly_grpc(grpc_port, clock), 120.0))
