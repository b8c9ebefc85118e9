"""Local NED <-> geodetic (WGS-84) conversion: the project's one place for it.

The local frame is North-East-Down in metres from a home point (``GeoPoint``), the frame of
MAVLink's ``LOCAL_POSITION_NED`` and of ``sim_vehicle``. Conversion is exact on the WGS-84
ellipsoid (geodetic -> ECEF -> rotate into the tangent plane at home), not a flat-earth
approximation, so it stays right over the 10 km scenario area and beyond; a test checks it
against pymap3d. Everything is plain float math (scalars) or numpy (arrays), no I/O.

Altitudes are ellipsoidal heights in metres; MAVLink's ``alt`` fields (nominally AMSL) are
treated as the same number, as SITL simulators do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from icsrl_mav.errors import ConfigError

WGS84_A_M = 6_378_137.0
"""WGS-84 semi-major axis."""
WGS84_F = 1.0 / 298.257223563
"""WGS-84 flattening."""
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
"""First eccentricity squared."""
WGS84_EP2 = WGS84_E2 / (1.0 - WGS84_E2)
"""Second eccentricity squared."""


@dataclass(frozen=True)
class GeoPoint:
    """A geodetic point: latitude/longitude in degrees, altitude in metres (ellipsoidal)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -90.0 <= self.lat_deg <= 90.0):
            raise ConfigError(f"GeoPoint: lat_deg must be in [-90, 90], got {self.lat_deg}")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ConfigError(f"GeoPoint: lon_deg must be in [-180, 180], got {self.lon_deg}")
        if not math.isfinite(self.alt_m):
            raise ConfigError(f"GeoPoint: alt_m must be finite, got {self.alt_m}")


def geodetic_to_ecef(lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray) -> tuple[np.ndarray, ...]:
    """WGS-84 geodetic (deg, deg, m) to Earth-centred Earth-fixed x, y, z (m)."""
    lat = np.radians(lat_deg)
    lon = np.radians(lon_deg)
    sin_lat = np.sin(lat)
    cos_lat = np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sin_lat**2)  # prime vertical radius of curvature
    x = (n + alt_m) * cos_lat * np.cos(lon)
    y = (n + alt_m) * cos_lat * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + alt_m) * sin_lat
    return x, y, z


def ecef_to_geodetic(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, ...]:
    """ECEF (m) to WGS-84 geodetic (deg, deg, m): Bowring's start, two Newton-style refinements.

    Sub-millimetre for points near the Earth's surface (anything a UAV reaches).
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    z = np.asarray(z, dtype=float)
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    theta = np.arctan2(z * WGS84_A_M, p * WGS84_B_M)
    lat = np.arctan2(z + WGS84_EP2 * WGS84_B_M * np.sin(theta) ** 3, p - WGS84_E2 * WGS84_A_M * np.cos(theta) ** 3)
    for _ in range(2):
        n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
        alt = p / np.maximum(np.cos(lat), 1e-12) - n
        lat = np.arctan2(z, p * (1.0 - WGS84_E2 * n / (n + alt)))
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    # Near the poles p/cos(lat) is ill-conditioned; use the z form there.
    alt = np.where(
        np.abs(np.cos(lat)) > 1e-3,
        p / np.maximum(np.abs(np.cos(lat)), 1e-12) - n,
        np.abs(z) / np.maximum(np.abs(np.sin(lat)), 1e-12) - n * (1.0 - WGS84_E2),
    )
    return np.degrees(lat), np.degrees(lon), alt


def _rotation_ecef_to_ned(home: GeoPoint) -> np.ndarray:
    """Rows: unit vectors north, east, down at ``home`` expressed in ECEF."""
    lat = math.radians(home.lat_deg)
    lon = math.radians(home.lon_deg)
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    return np.array(
        [
            [-sl * co, -sl * so, cl],  # north
            [-so, co, 0.0],  # east
            [-cl * co, -cl * so, -sl],  # down
        ]
    )


def ned_to_geodetic(
    north_m: np.ndarray | float, east_m: np.ndarray | float, down_m: np.ndarray | float, home: GeoPoint
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local NED offsets (m) from ``home`` to geodetic (lat_deg, lon_deg, alt_m). Arrays broadcast."""
    r = _rotation_ecef_to_ned(home)
    n = np.asarray(north_m, dtype=float)
    e = np.asarray(east_m, dtype=float)
    d = np.asarray(down_m, dtype=float)
    x0, y0, z0 = geodetic_to_ecef(np.float64(home.lat_deg), np.float64(home.lon_deg), np.float64(home.alt_m))
    x = x0 + r[0, 0] * n + r[1, 0] * e + r[2, 0] * d
    y = y0 + r[0, 1] * n + r[1, 1] * e + r[2, 1] * d
    z = z0 + r[0, 2] * n + r[1, 2] * e + r[2, 2] * d
    return ecef_to_geodetic(x, y, z)


def geodetic_to_ned(
    lat_deg: np.ndarray | float, lon_deg: np.ndarray | float, alt_m: np.ndarray | float, home: GeoPoint
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Geodetic (deg, deg, m) to local NED offsets (north_m, east_m, down_m) from ``home``."""
    r = _rotation_ecef_to_ned(home)
    x, y, z = geodetic_to_ecef(np.asarray(lat_deg, float), np.asarray(lon_deg, float), np.asarray(alt_m, float))
    x0, y0, z0 = geodetic_to_ecef(np.float64(home.lat_deg), np.float64(home.lon_deg), np.float64(home.alt_m))
    dx, dy, dz = x - x0, y - y0, z - z0
    north = r[0, 0] * dx + r[0, 1] * dy + r[0, 2] * dz
    east = r[1, 0] * dx + r[1, 1] * dy + r[1, 2] * dz
    down = r[2, 0] * dx + r[2, 1] * dy + r[2, 2] * dz
    return north, east, down


class NedFrame:
    """The local NED frame at one home point, with the home's ECEF position and rotation cached.

    Same results as :func:`ned_to_geodetic` / :func:`geodetic_to_ned` but for scalars in plain
    ``math`` (a few microseconds a call), for telemetry encoders that convert every message.
    """

    def __init__(self, home: GeoPoint) -> None:
        self.home = home
        x0, y0, z0 = geodetic_to_ecef(np.float64(home.lat_deg), np.float64(home.lon_deg), np.float64(home.alt_m))
        self._x0, self._y0, self._z0 = float(x0), float(y0), float(z0)
        self._r = tuple(tuple(float(v) for v in row) for row in _rotation_ecef_to_ned(home))

    def to_geodetic(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """Local NED (m) to (lat_deg, lon_deg, alt_m)."""
        (rn0, rn1, rn2), (re0, re1, re2), (rd0, rd1, rd2) = self._r
        x = self._x0 + rn0 * north_m + re0 * east_m + rd0 * down_m
        y = self._y0 + rn1 * north_m + re1 * east_m + rd1 * down_m
        z = self._z0 + rn2 * north_m + re2 * east_m + rd2 * down_m
        p = math.hypot(x, y)
        lon = math.atan2(y, x)
        theta = math.atan2(z * WGS84_A_M, p * WGS84_B_M)
        lat = math.atan2(
            z + WGS84_EP2 * WGS84_B_M * math.sin(theta) ** 3, p - WGS84_E2 * WGS84_A_M * math.cos(theta) ** 3
        )
        for _ in range(2):
            n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * math.sin(lat) ** 2)
            alt = p / max(math.cos(lat), 1e-12) - n
            lat = math.atan2(z, p * (1.0 - WGS84_E2 * n / (n + alt)))
        n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * math.sin(lat) ** 2)
        if abs(math.cos(lat)) > 1e-3:
            alt = p / abs(math.cos(lat)) - n
        else:
            alt = abs(z) / max(abs(math.sin(lat)), 1e-12) - n * (1.0 - WGS84_E2)
        return math.degrees(lat), math.degrees(lon), alt

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m) to local NED (north_m, east_m, down_m)."""
        lat = math.radians(lat_deg)
        lon = math.radians(lon_deg)
        sin_lat = math.sin(lat)
        cos_lat = math.cos(lat)
        n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sin_lat**2)
        dx = (n + alt_m) * cos_lat * math.cos(lon) - self._x0
        dy = (n + alt_m) * cos_lat * math.sin(lon) - self._y0
        dz = (n * (1.0 - WGS84_E2) + alt_m) * sin_lat - self._z0
        (rn0, rn1, rn2), (re0, re1, re2), (rd0, rd1, rd2) = self._r
        return (
            rn0 * dx + rn1 * dy + rn2 * dz,
            re0 * dx + re1 * dy + re2 * dz,
            rd0 * dx + rd1 * dy + rd2 * dz,
        )
