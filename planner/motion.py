"""A ground vehicle's speed and energy over terrain: time and energy of a route.

The speed model is Tobler's hiking function normalised to flat ground and capped at the
vehicle's top speed::

    v(g) = v_top * min(1, exp(-a (|g - g*| - |g*|)))

with ``g`` the signed grade (rise over run, dimensionless), ``a`` the decay (Tobler:
3.5) and ``g*`` the grade of fastest travel (Tobler: -0.05, slightly downhill). On flat
ground and gentle descents the vehicle runs at its top speed; climbs slow it, and so do
descents steeper than about ``2 g*`` (it brakes). Tobler fitted walkers; a wheeled UGV
slows on climbs for the same reason (power at the wheels is bounded), so the shape
serves with ``a`` and ``v_top`` fitted to the vehicle.

The energy model is rolling resistance plus climbing at the wheels, through a drivetrain
efficiency::

    W = m g0 (c_rr * run + rise)        (J, per stretch; run = plan length)
    E = W / eta          where W > 0
    E = -r |W|           where W < 0    (r: the share regenerative braking recovers)

``c_rr * run`` is the rolling resistance ``c_rr m g0 cos(theta)`` over the surface
length ``run / cos(theta)``. Aerodynamic drag is left out: at a UGV's few metres per
second it is a small fraction of rolling resistance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.errors import InvalidInputError
from planner.types import FloatArray

G0_M_S2 = 9.80665
"""Standard gravity, m/s^2."""

TOBLER_DECAY = 3.5
TOBLER_FASTEST_GRADE = -0.05


@dataclass(frozen=True, kw_only=True)
class GroundMotion:
    """Speed by grade and energy use of a ground vehicle (module docstring).

    Attributes
    ----------
    top_speed_m_s : float
        ``v_top``: speed on flat ground, the cap everywhere, m/s.
    decay : float
        ``a``: how fast grade slows the vehicle (Tobler: 3.5; at grade 0.2 the speed
        is ``exp(-0.7)`` = 0.50 of the top speed).
    fastest_grade : float
        ``g*``: the (signed, <= 0) grade at which the curve peaks before the cap.
    mass_kg : float
        Vehicle mass with payload, kg.
    rolling_resistance : float
        ``c_rr``, dimensionless (0.01 tarmac, 0.02-0.05 gravel and dirt tracks, 0.05-0.1
        grass, 0.1-0.3 sand or mud).
    efficiency : float
        ``eta``: battery to wheel, in (0, 1].
    regeneration : float
        ``r``: the share of the braking work on descents recovered, in [0, 1).
    """

    top_speed_m_s: float
    decay: float = TOBLER_DECAY
    fastest_grade: float = TOBLER_FASTEST_GRADE
    mass_kg: float = 50.0
    rolling_resistance: float = 0.05
    efficiency: float = 0.7
    regeneration: float = 0.0

    def __post_init__(self) -> None:
        checks = (
            ("top_speed_m_s", self.top_speed_m_s > 0 and np.isfinite(self.top_speed_m_s)),
            ("decay", 0 <= self.decay < 100),
            ("fastest_grade", -1 < self.fastest_grade <= 0),
            ("mass_kg", self.mass_kg > 0 and np.isfinite(self.mass_kg)),
            ("rolling_resistance", 0 <= self.rolling_resistance < 1),
            ("efficiency", 0 < self.efficiency <= 1),
            ("regeneration", 0 <= self.regeneration < 1),
        )
        for name, ok in checks:
            if not ok:
                raise InvalidInputError(f"{name} is out of range: {getattr(self, name)}")

    def speed_m_s(self, grade: FloatArray) -> FloatArray:
        """Return the speed at signed grades `grade` (any shape, rise over run), m/s."""
        g = np.asarray(grade, dtype=np.float64)
        star = self.fastest_grade
        slow = np.exp(-self.decay * (np.abs(g - star) - abs(star)))
        return np.asarray(self.top_speed_m_s * np.minimum(slow, 1.0), dtype=np.float64)

    def pace(self, run_m: FloatArray, rise_m: FloatArray) -> FloatArray:
        """Return ``v_top / v(rise / run)`` (>= 1) of stretches: time per metre, in top-speed units.

        `run_m` and `rise_m` have one shape; a stretch with no run counts as flat.
        """
        run = np.asarray(run_m, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            grade = np.where(run > 0, np.asarray(rise_m, dtype=np.float64) / run, 0.0)
        return np.asarray(self.top_speed_m_s / self.speed_m_s(grade), dtype=np.float64)

    def time_s(self, xyz_m: FloatArray) -> float:
        """Return the time to drive the polyline `xyz_m` (P, 3), seconds (local ENU metres)."""
        run, rise, surface = _stretches(xyz_m)
        if not len(run):
            return 0.0
        return float(np.sum(surface * self.pace(run, rise)) / self.top_speed_m_s)

    def energy_j(self, xyz_m: FloatArray) -> float:
        """Return the energy drawn to drive the polyline `xyz_m` (P, 3), joules."""
        run, rise, _ = _stretches(xyz_m)
        work = self.mass_kg * G0_M_S2 * (self.rolling_resistance * run + rise)
        drawn = np.where(work > 0, work / self.efficiency, self.regeneration * work)
        return float(drawn.sum())

    def speeds_m_s(self, xyz_m: FloatArray) -> FloatArray:
        """Return (P - 1,) the modelled speed along each segment of `xyz_m` (P, 3), m/s."""
        run, rise, _ = _stretches(xyz_m)
        return np.asarray(self.top_speed_m_s / self.pace(run, rise), dtype=np.float64)

    def ground_speeds_m_s(self, xyz_m: FloatArray) -> FloatArray:
        """Return (P - 1,) the horizontal speed over each segment, m/s.

        What an autopilot holds (ArduRover and PX4 rover control the 2-D ground speed):
        the modelled speed along the slope times ``run / surface``, so that a segment's
        run at this speed takes the model's time.
        """
        run, rise, surface = _stretches(xyz_m)
        along = self.top_speed_m_s / self.pace(run, rise)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.asarray(np.where(surface > 0, along * run / surface, along), np.float64)


def _stretches(xyz_m: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(run, rise, surface length) of each segment of a polyline (P, 3), metres."""
    xyz = np.asarray(xyz_m, dtype=np.float64).reshape(-1, 3)
    step = np.diff(xyz, axis=0)
    run = np.hypot(step[:, 0], step[:, 1])
    return run, step[:, 2], np.hypot(run, step[:, 2])
