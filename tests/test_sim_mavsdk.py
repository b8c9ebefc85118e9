"""MAVSDK flies the vehicle: the native ``mavsdk`` 4.x binding (vehicle from ``icsrl sim``) and
``mavsdk-grpc`` with its bundled ``mavsdk_server``.

MAVSDK gives no vehicle clock, so each wait states its limit in vehicle seconds and is
converted to wall time with the known speed-up (plus a margin for a loaded CI machine).
"""

from __future__ import annotations

import asyncio
import importlib.util
import math
import shutil
import socket
import sys
from collections.abc import AsyncGenerator, Callable
from pathlib import Path
from typing import TypeVar

import pytest

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")

from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.offboard import VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode  # noqa: E402

from sim_vehicle.harness import VehicleProcess  # noqa: E402

SPEEDUP = 5.0
HOME = (47.397742, 8.545594, 488.0)
TAKEOFF_ALT_M = 10.0
VN_M_S, VE_M_S = 4.0, 3.0
ICSRL = shutil.which("icsrl", path=str(Path(sys.executable).parent))
T = TypeVar("T")
HAS_MAVSDK_GRPC = importlib.util.find_spec("mavsdk_grpc") is not None  # ships its own mavsdk_server


def wall_s(vehicle_s: float) -> float:
    """Wall-clock allowance for ``vehicle_s`` of vehicle time."""
    return 2.0 * vehicle_s / SPEEDUP + 5.0


async def first(stream: AsyncGenerator[T, None], done: Callable[[T], bool], vehicle_s: float, what: str) -> T:
    """The first item of ``stream`` with ``done(item)``, within ``vehicle_s`` of vehicle time."""
    last: list[T] = []

    async def scan() -> T:
        async for item in stream:
            last[:] = [item]
            if done(item):
                return item
        raise AssertionError(f"{what}: stream ended")

    try:
        return await asyncio.wait_for(scan(), wall_s(vehicle_s))
    except TimeoutError:
        raise AssertionError(f"{what}: not within {vehicle_s} s of vehicle time; last value {last}") from None
    finally:
        await stream.aclose()


async def fly(port: int) -> None:
    config = mavsdk_asyncio.Configuration.create_with_component_type(mavsdk_asyncio.ComponentType.GROUND_STATION)
    async with mavsdk_asyncio.Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"tcpout://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=15.0)
        assert system is not None, "MAVSDK found no autopilot within 15 s"
        telemetry, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

        health = await first(
            telemetry.subscribe_health(),
            lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable,
            vehicle_s=10,
            what="health ready",
        )
        assert health.is_gyrometer_calibration_ok and health.is_accelerometer_calibration_ok, health
        assert health.is_magnetometer_calibration_ok and health.is_local_position_ok, health
        home = await first(telemetry.subscribe_home(), lambda h: True, vehicle_s=5, what="home")
        err = (
            abs(home.latitude_deg - HOME[0]),
            abs(home.longitude_deg - HOME[1]),
            abs(home.absolute_altitude_m - HOME[2]),
        )
        assert err[0] < 1e-6 and err[1] < 1e-6 and err[2] < 0.01, f"home off by {err} (deg, deg, m)"
        pos = await first(telemetry.subscribe_position(), lambda p: True, vehicle_s=5, what="position")
        assert abs(pos.relative_altitude_m) < 0.1, f"on the ground but relative altitude {pos.relative_altitude_m} m"

        await action.arm()
        await first(telemetry.subscribe_armed(), bool, vehicle_s=5, what="armed")
        await action.set_takeoff_altitude(TAKEOFF_ALT_M)
        await action.takeoff()
        await first(
            telemetry.subscribe_position(),
            lambda p: p.relative_altitude_m >= TAKEOFF_ALT_M - 0.5,
            vehicle_s=20,
            what=f"climb to {TAKEOFF_ALT_M} m",
        )
        await first(telemetry.subscribe_in_air(), bool, vehicle_s=5, what="in air")

        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await offboard.start()
        await first(
            telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, vehicle_s=5, what="offboard mode"
        )
        start = await telemetry.position_velocity_ned()
        await offboard.set_velocity_ned(VelocityNedYaw(VN_M_S, VE_M_S, 0.0, 0.0))
        fast = await first(
            telemetry.subscribe_position_velocity_ned(),
            lambda pv: math.hypot(pv.velocity.north_m_s - VN_M_S, pv.velocity.east_m_s - VE_M_S) < 0.2,
            vehicle_s=10,
            what="velocity within 0.2 m/s of the command",
        )
        await asyncio.sleep(5.0 / SPEEDUP)  # fly on for about 5 s of vehicle time
        end = await telemetry.position_velocity_ned()
        dn = end.position.north_m - start.position.north_m
        de = end.position.east_m - start.position.east_m
        bearing_err_deg = abs(math.degrees(math.atan2(de, dn) - math.atan2(VE_M_S, VN_M_S)))
        assert math.hypot(dn, de) > 10.0, f"moved only {math.hypot(dn, de):.1f} m under offboard velocity control"
        assert bearing_err_deg < 3.0, f"moved at a bearing {bearing_err_deg:.1f} deg off the command (> limit 3 deg)"
        assert abs(fast.position.down_m + TAKEOFF_ALT_M) < 1.0, f"altitude drifted: down {fast.position.down_m:.2f} m"
        await offboard.stop()

        await action.land()
        await first(telemetry.subscribe_in_air(), lambda a: not a, vehicle_s=20, what="landed")
        await first(telemetry.subscribe_armed(), lambda a: not a, vehicle_s=5, what="disarmed after landing")


@pytest.mark.skipif(ICSRL is None, reason="icsrl console script not installed")
def test_mavsdk_connects_reads_telemetry_arms_takes_off_flies_offboard_velocity_and_lands() -> None:
    home = ",".join(str(x) for x in HOME)
    with VehicleProcess([str(ICSRL), "sim"], "--speedup", str(SPEEDUP), "--home", home) as vehicle:
        asyncio.run(asyncio.wait_for(fly(vehicle.port), 120.0))


async def fly_grpc(port: int, grpc_port: int) -> None:
    from mavsdk_grpc import System

    drone = System(port=grpc_port)  # starts the bundled mavsdk_server on grpc_port
    try:
        await drone.connect(system_address=f"tcpout://127.0.0.1:{port}")
        await first(drone.core.connection_state(), lambda s: s.is_connected, vehicle_s=30, what="connected")
        await first(
            drone.telemetry.health(),
            lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable,
            vehicle_s=10,
            what="health ready",
        )
        mode = await first(drone.telemetry.flight_mode(), lambda m: True, vehicle_s=5, what="flight mode")
        assert mode.name == "STABILIZED", f"ArduCopter STABILIZE shown by MAVSDK as {mode}"
        await drone.action.arm()
        await drone.action.set_takeoff_altitude(5.0)
        await drone.action.takeoff()
        await first(drone.telemetry.position(), lambda p: p.relative_altitude_m > 4.5, vehicle_s=20, what="climb")
        await drone.action.land()
        await first(drone.telemetry.armed(), lambda a: not a, vehicle_s=20, what="landed and disarmed")
    finally:
        drone._stop_mavsdk_server()


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(not HAS_MAVSDK_GRPC, reason="mavsdk-grpc not installed")
def test_mavsdk_grpc_server_connects_arms_takes_off_and_lands() -> None:
    with VehicleProcess([sys.executable, "-m", "sim_vehicle"], "--speedup", str(SPEEDUP)) as vehicle:
        asyncio.run(asyncio.wait_for(fly_grpc(vehicle.port, free_tcp_port()), 120.0))
