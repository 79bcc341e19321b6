"""Simulation orbit of an ALOS-like satellite, integrated in the Earth-fixed frame.

The state is ECEF [x, y, z, vx, vy, vz] (m, m/s); time is in seconds from an
epoch of the caller's choosing.  The force model is two-body plus J2 (exact
form, docs/models.md), optionally the J3 and J4 zonal terms (EGM96,
factors.zonal_gravity), together with the Coriolis and centrifugal
terms of the frame rotating at OMEGA_E about z.

The PRISM paper Eq. 12 prints the rotation terms with sign errors: its Y equation has
+2 omega xdot where the physics has -2 omega xdot, and its Z J2 factor uses
(1 - 5 z^2/r^2) where the exact form has (3 - 5 z^2/r^2).  This module
implements the physics, not the misprint.
"""

import numpy as np
from scipy.integrate import solve_ivp

from pbcal.factors.constants import A_E, GM
from pbcal.factors.gravity import OMEGA_VEC, frame_acceleration, gravity
from pbcal.factors.zonal_gravity import zonal_gravity

_RTOL = 1e-12
_ATOL = np.array([1e-6, 1e-6, 1e-6, 1e-9, 1e-9, 1e-9])  # m, m/s


def acceleration_ecef(r, v, j3_j4=False):
    """Total acceleration in the rotating ECEF frame, r and v (..., 3).

        a = g(r) [+ g_J3(r) + g_J4(r)] - 2 Omega x v - Omega x (Omega x r),  Omega = (0, 0, OMEGA_E)

    with g the two-body + J2 gravity of pbcal.factors.gravity (the same code the
    Kepler/J2 platform models use) and g_J3, g_J4 of pbcal.factors.zonal_gravity.
    """
    a = gravity(r) + frame_acceleration(r, v)
    return a + zonal_gravity(r) if j3_j4 else a


class OrbitArc:
    """Dense solution of an integrated orbit over [t0, t1] (seconds).

    Holds one DOP853 dense-output piece integrated forward from the reference
    time and/or one integrated backward from it; state(t) evaluates the piece
    covering t.  Interpolation error is below 1 mm in position over the span
    (checked in tests/test_orbit.py against direct solver output).
    """

    def __init__(self, t0, t1, t_ref, forward, backward):
        self.t0 = float(t0)
        self.t1 = float(t1)
        self._t_ref = float(t_ref)
        self._forward = forward
        self._backward = backward

    def state(self, t):
        """ECEF state (N, 6) [x, y, z, vx, vy, vz] at times t (scalar or (N,))."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if np.any(t < self.t0) or np.any(t > self.t1):
            raise ValueError(f"time outside the orbit arc span [{self.t0}, {self.t1}] s")
        out = np.empty((t.size, 6))
        ahead = t >= self._t_ref
        if np.any(ahead):
            out[ahead] = self._forward(t[ahead]).T
        if np.any(~ahead):
            out[~ahead] = self._backward(t[~ahead]).T
        return out

    def position(self, t):
        """ECEF position (N, 3) at times t."""
        return self.state(t)[:, :3]

    def velocity(self, t):
        """ECEF velocity (N, 3) at times t."""
        return self.state(t)[:, 3:]


def integrate_orbit(state0, t0, t_start, t_end, j3_j4=False):
    """Integrate the ECEF state state0 (6,) given at t0 so as to cover [t_start, t_end].

    Equations of motion: dr/dt = v, dv/dt = acceleration_ecef(r, v, j3_j4).  Integrates
    forward from t0 to t_end if t_end > t0 and backward from t0 to t_start if
    t_start < t0, with scipy solve_ivp, DOP853, rtol=1e-12, atol=1e-6 m
    (positions) / 1e-9 m/s (velocities), dense_output=True.
    """
    if not t_start < t_end:
        raise ValueError(f"empty span [{t_start}, {t_end}] s")
    y0 = np.asarray(state0, dtype=float)

    def rhs(_t, y):
        return np.concatenate([y[3:], acceleration_ecef(y[:3], y[3:], j3_j4)])

    def piece(t_stop):
        sol = solve_ivp(rhs, (t0, t_stop), y0, method="DOP853",
                        rtol=_RTOL, atol=_ATOL, dense_output=True)
        if not sol.success:
            raise RuntimeError(f"orbit integration failed: {sol.message}")
        return sol.sol

    forward = piece(t_end) if t_end > t0 else None
    backward = piece(t_start) if t_start < t0 else None
    return OrbitArc(t_start, t_end, t0, forward, backward)


def alos_like_state(lat_deg, lon_deg, altitude=691650.0, inclination_deg=98.16, descending=True):
    """ECEF state (6,) of a circular orbit over geocentric (lat, lon) on a pass.

    Semi-major axis a = A_E + altitude (altitude above the equator, as ALOS'
    691.65 km is quoted); the sub-satellite point is at geocentric latitude
    lat and longitude lon.  Built in the inertial frame aligned with ECEF at
    this instant:

        sin(lat) = sin(i) sin(u)          argument of latitude u,
        u = asin(sin(lat)/sin(i))         ascending pass (cos u > 0),
        u = pi - asin(sin(lat)/sin(i))    descending pass (cos u < 0),
        RAAN = lon - atan2(cos(i) sin(u), cos(u)),
        r = a R3(-RAAN) R1(-i) [cos u, sin u, 0],
        v_inertial = sqrt(GM/a) R3(-RAAN) R1(-i) [-sin u, cos u, 0],
        v_ecef = v_inertial - Omega x r.
    """
    a = A_E + altitude
    lat, lon, inc = np.radians([lat_deg, lon_deg, inclination_deg])
    s = np.sin(lat) / np.sin(inc)
    if abs(s) > 1:
        raise ValueError(f"latitude {lat_deg} deg not reached by inclination {inclination_deg} deg")
    u = np.arcsin(s)
    if descending:
        u = np.pi - u
    raan = lon - np.arctan2(np.cos(inc) * np.sin(u), np.cos(u))
    ci, si, cr, sr = np.cos(inc), np.sin(inc), np.cos(raan), np.sin(raan)
    p = np.array([cr, sr, 0.0])            # towards the ascending node
    q = np.array([-sr * ci, cr * ci, si])  # in-plane, 90 deg ahead of the node
    r = a * (np.cos(u) * p + np.sin(u) * q)
    v_inertial = np.sqrt(GM / a) * (-np.sin(u) * p + np.cos(u) * q)
    return np.concatenate([r, v_inertial - np.cross(OMEGA_VEC, r)])
