"""icsrl_mav.geo agrees with pymap3d to well under a millimetre over the scenario area and beyond."""

from __future__ import annotations

import numpy as np
import pymap3d
import pytest

from icsrl_mav.errors import ConfigError
from icsrl_mav.geo import GeoPoint, NedFrame, geodetic_to_ned, ned_to_geodetic

HOMES = [
    GeoPoint(-35.363262, 149.165237, 584.0),  # ArduPilot SITL default
    GeoPoint(47.397742, 8.545594, 488.0),  # PX4 SITL default
    GeoPoint(0.0, 0.0, 0.0),
    GeoPoint(78.2, 15.6, 30.0),  # high latitude
    GeoPoint(-12.0, -179.99, 10.0),  # next to the antimeridian
]
TOL_M = 1e-4
DEG_TO_M = 111_320.0


@pytest.fixture
def offsets() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(7)
    n = rng.uniform(-20_000, 20_000, 200)
    e = rng.uniform(-20_000, 20_000, 200)
    d = rng.uniform(-3_000, 100, 200)
    return n, e, d


@pytest.mark.parametrize("home", HOMES, ids=lambda h: f"{h.lat_deg},{h.lon_deg}")
def test_ned_to_geodetic_matches_pymap3d(home: GeoPoint, offsets: tuple[np.ndarray, ...]) -> None:
    n, e, d = offsets
    lat, lon, alt = ned_to_geodetic(n, e, d, home)
    ref_lat, ref_lon, ref_alt = pymap3d.ned2geodetic(n, e, d, home.lat_deg, home.lon_deg, home.alt_m)
    dlon = (lon - ref_lon + 180.0) % 360.0 - 180.0
    worst_m = max(
        np.max(np.abs(lat - ref_lat)) * DEG_TO_M,
        np.max(np.abs(dlon) * np.cos(np.radians(ref_lat))) * DEG_TO_M,
        np.max(np.abs(alt - ref_alt)),
    )
    assert worst_m < TOL_M, f"ned_to_geodetic differs from pymap3d by {worst_m:.2e} m (> limit {TOL_M} m)"


@pytest.mark.parametrize("home", HOMES, ids=lambda h: f"{h.lat_deg},{h.lon_deg}")
def test_geodetic_to_ned_matches_pymap3d_and_inverts(home: GeoPoint, offsets: tuple[np.ndarray, ...]) -> None:
    n, e, d = offsets
    lat, lon, alt = pymap3d.ned2geodetic(n, e, d, home.lat_deg, home.lon_deg, home.alt_m)
    got = np.array(geodetic_to_ned(lat, lon, alt, home))
    ref = np.array(pymap3d.geodetic2ned(lat, lon, alt, home.lat_deg, home.lon_deg, home.alt_m))
    assert np.max(np.abs(got - ref)) < TOL_M, (
        f"geodetic_to_ned differs from pymap3d by {np.max(np.abs(got - ref)):.2e} m"
    )
    assert np.max(np.abs(got - np.array([n, e, d]))) < TOL_M, "geodetic_to_ned does not invert ned_to_geodetic"


@pytest.mark.parametrize("home", HOMES, ids=lambda h: f"{h.lat_deg},{h.lon_deg}")
def test_scalar_frame_matches_array_functions(home: GeoPoint, offsets: tuple[np.ndarray, ...]) -> None:
    frame = NedFrame(home)
    for n, e, d in zip(*offsets, strict=True):
        lat, lon, alt = frame.to_geodetic(float(n), float(e), float(d))
        ref = pymap3d.ned2geodetic(n, e, d, home.lat_deg, home.lon_deg, home.alt_m)
        err_m = abs(lat - ref[0]) * DEG_TO_M + abs((lon - ref[1] + 180) % 360 - 180) * DEG_TO_M + abs(alt - ref[2])
        assert err_m < TOL_M, f"NedFrame.to_geodetic off by {err_m:.2e} m at ({n:.0f}, {e:.0f}, {d:.0f})"
        back = frame.to_ned(lat, lon, alt)
        assert np.allclose(back, (n, e, d), atol=TOL_M), f"NedFrame.to_ned({lat}, {lon}, {alt}) = {back}"


def test_home_maps_to_zero_and_bad_points_are_refused() -> None:
    home = HOMES[0]
    assert np.allclose(NedFrame(home).to_ned(home.lat_deg, home.lon_deg, home.alt_m), (0, 0, 0), atol=1e-6)
    for bad in ((91.0, 0.0), (0.0, 181.0), (float("nan"), 0.0)):
        with pytest.raises(ConfigError):
            GeoPoint(*bad)
