"""The friendly's sensor: which hostiles it sees, and noisy measurements of them.

A hostile is *visible* when it is inside ``sensor_range_m`` of the friendly. Every step, each
*measured* hostile (the visible ones; every hostile with ``measure_all``, which builds intent-
model data sets) gets a fresh measurement: its true position and velocity plus independent
Gaussian noise of ``pos_noise_m`` and ``vel_noise_m_s`` per coordinate. Noise is drawn only for
the measured hostiles, which are few, on flat ``(K * N)`` indices; the others keep stale values
that nothing reads (the world's public views put NaN there).

The arrays are hostile-major float32 like the hostile kernel's, allocated once and always
written in place, so a holder (the world facade) may keep references to them.
"""

from __future__ import annotations

import numpy as np

from icsrl_mav.scenario import ScenarioConfig
from icsrl_mav.world.hostiles import HOSTILE_DTYPE, Hostiles


class Sensor:
    """Visibility and measurements of K hostiles in N worlds.

    ``visible`` ``(K, N)``: inside sensor range at the last measurement. ``measured`` ``(K, N)``:
    holds a measurement (``visible``, or everything with ``measure_all``). ``meas`` ``(4, K, N)``:
    measured north_m, east_m, vn_m_s, ve_m_s, valid where ``measured``.
    """

    def __init__(self, config: ScenarioConfig, n: int, *, measure_all: bool = False) -> None:
        k = config.n_hostiles
        self.config = config
        self.n = n
        self.measure_all = measure_all
        self.meas = np.zeros((4, k, n), HOSTILE_DTYPE)
        self.measured = np.zeros((k, n), bool)
        self.visible = np.zeros((k, n), bool)
        self.last_all: tuple[np.ndarray, np.ndarray] | None = None
        """After a measurement of every world without ``measure_all``: the flat ``(K, N)`` indices of
        the visible hostiles, ascending, and their ``(4, M)`` measurements (``meas[:, :, flat]``);
        None after any other measurement."""

    def measure(
        self, d2: np.ndarray, hostiles: Hostiles, rng: np.random.Generator, idx: np.ndarray | None = None
    ) -> None:
        """Measure from squared friendly-hostile distances ``d2`` ``(K, N)``, in every world or in
        the worlds ``idx`` only."""
        c, n = self.config, self.n
        r2 = HOSTILE_DTYPE(c.sensor_range_m**2)
        self.last_all = None
        if idx is None:
            np.less(d2, r2, out=self.visible)
            if self.measure_all:
                self.measured.fill(True)
            else:
                np.copyto(self.measured, self.visible)
            flat = np.flatnonzero(self.measured)
        else:
            sub = d2[:, idx] < r2
            self.visible[:, idx] = sub
            taken = np.ones_like(sub) if self.measure_all else sub
            self.measured[:, idx] = taken
            kk, jj = np.nonzero(taken)
            flat = kk * n + idx[jj]
        if not flat.size:
            return
        noise = rng.standard_normal((4, flat.size), dtype=HOSTILE_DTYPE)
        v = HOSTILE_DTYPE(c.hostile_speed_m_s)
        sp, sv = HOSTILE_DTYPE(c.pos_noise_m), HOSTILE_DTYPE(c.vel_noise_m_s)
        new = np.empty((4, flat.size), HOSTILE_DTYPE)
        np.add(hostiles.north_m.ravel()[flat], sp * noise[0], out=new[0])
        np.add(hostiles.east_m.ravel()[flat], sp * noise[1], out=new[1])
        np.add(v * hostiles.dir_north.ravel()[flat], sv * noise[2], out=new[2])
        np.add(v * hostiles.dir_east.ravel()[flat], sv * noise[3], out=new[3])
        self.meas.reshape(4, -1)[:, flat] = new
        if idx is None and not self.measure_all:
            self.last_all = (flat, new)

    def measured_pair(self, first: int) -> np.ndarray:
        """World-major ``(N, K, 2)`` float64 of ``meas[first]``, ``meas[first + 1]``; NaN where not measured."""
        out = np.stack([self.meas[first].T, self.meas[first + 1].T], axis=-1).astype(float)
        out[~self.measured.T] = np.nan
        return out
