"""Parameter-free platform pieces built from vendor metadata: interpolated ephemeris and
attitude, composed into an ``Exterior`` (the same interface as the platform models).

Times are float seconds on the product's own time scale (usually UTC) counted from an epoch
the reader chooses (e.g. midnight of the acquisition day); ``MetadataPlatform`` turns pbcal's
tau (seconds from the first image line) into that time: t = t_first + tau.

Pieces:
- ``lagrange_weights`` / ``LagrangeEphemeris``: Lagrange interpolation of sampled positions
  (and velocities) on the n nearest samples (n = 8 by default: 4 before, 4 after; the window
  is chosen per time and clipped at the ends of the list).
- ``quaternion_to_rotation``: rotation matrix of a quaternion, active sense (R v = q v q*),
  normalised inside, with its derivative w.r.t. the four components.
- ``QuaternionPolynomialAttitude``: quaternion components as polynomials of normalised time
  (t - offset) / scale (Pleiades DIMAP v1).
- ``QuaternionSampleAttitude``: sampled quaternions, component-wise Lagrange interpolation
  (n = 2 is normalised linear interpolation, ~ slerp for small steps) after aligning signs.
- ``AngleSampleAttitude``: three sampled angles interpolated per component (Lagrange) and
  composed by a caller-supplied rotation function of the angles.
- ``OrbitalFrameAttitude``: body attitude given relative to the orbital frame built from the
  interpolated ECEF position and velocity (SPOT 1-5).
- ``MetadataPlatform``: projection centre + camera rotation R (camera -> ECEF) =
  R_body(t) @ camera_to_body, optionally with velocity aberration; ``blocks`` is empty.

Every attitude piece has ``rotation(t) -> (R (N, 3, 3), dR/dt (N, 3, 3))``.
"""

import numpy as np

from .exterior import Exterior

ECEF = "ecef"              # same value as platform_models.ECEF
C_LIGHT = 299792458.0      # speed of light [m/s] (belongs in constants.py; kept here, see report)


def lagrange_weights(nodes, t, n_points=8):
    """Window start (N,), weights (N, n) and derivative weights (N, n) of Lagrange
    interpolation on the `n_points` nodes nearest to each t (nodes sorted ascending).

    The window holds n/2 nodes at or before t and n/2 after (clipped to the list); the value
    at t is sum_k w_k y[start + k]."""
    nodes = np.asarray(nodes, dtype=float)
    t = np.atleast_1d(np.asarray(t, dtype=float))
    m = nodes.size
    n = min(int(n_points), m)
    if n < 2:
        raise ValueError("Lagrange interpolation needs at least 2 samples")
    start = np.searchsorted(nodes, t, side="right") - n // 2
    start = np.clip(start, 0, m - n)
    idx = start[:, None] + np.arange(n)[None, :]
    x = nodes[idx]                                   # (N, n)
    d = t[:, None] - x                               # t - x_j
    diff = x[:, :, None] - x[:, None, :]             # x_k - x_j
    eye = np.eye(n, dtype=bool)
    diff[:, eye] = 1.0
    denom = np.prod(diff, axis=2)                    # prod_{j != k} (x_k - x_j)
    # numerator prod_{j != k} (t - x_j) and its derivative, without dividing by (t - x_k)
    dd = np.broadcast_to(d[:, None, :], (t.size, n, n)).copy()
    dd[:, eye] = 1.0
    num = np.prod(dd, axis=2)
    dnum = np.zeros_like(num)
    for i in range(n):
        di = dd.copy()
        di[:, :, i] = 1.0
        term = np.prod(di, axis=2)
        term[:, i] = 0.0                             # j = i is excluded from the product for k = i
        dnum += term
    return start, num / denom, dnum / denom


def lagrange_interpolate(nodes, values, t, n_points=8):
    """Values (N, d) and time derivatives (N, d) of samples `values` (M, d) at times t."""
    values = np.asarray(values, dtype=float)
    start, w, dw = lagrange_weights(nodes, t, n_points)
    idx = start[:, None] + np.arange(w.shape[1])[None, :]
    y = values[idx]                                  # (N, n, d)
    return np.einsum("nk,nkd->nd", w, y), np.einsum("nk,nkd->nd", dw, y)


def _check_times(times, what):
    times = np.asarray(times, dtype=float)
    if times.ndim != 1 or times.size < 2:
        raise ValueError(f"{what}: need at least 2 samples")
    if np.any(np.diff(times) <= 0):
        raise ValueError(f"{what}: sample times must increase strictly")
    return times


class LagrangeEphemeris:
    """ECEF positions (and velocities) sampled at `times`, Lagrange-interpolated on
    `n_points` samples. ``state(t)`` gives position (N, 3) and velocity (N, 3): the
    interpolated velocity samples when given, else the derivative of the position
    interpolant."""

    def __init__(self, times, positions, velocities=None, n_points=8):
        self.times = _check_times(times, "ephemeris")
        self.positions = np.asarray(positions, dtype=float).reshape(-1, 3)
        self.velocities = None if velocities is None else np.asarray(velocities, dtype=float).reshape(-1, 3)
        if self.positions.shape[0] != self.times.size or (
                self.velocities is not None and self.velocities.shape[0] != self.times.size):
            raise ValueError("ephemeris: times, positions and velocities differ in length")
        self.n_points = int(n_points)

    @property
    def span(self):
        return float(self.times[0]), float(self.times[-1])

    def state(self, t):
        X, dX = lagrange_interpolate(self.times, self.positions, t, self.n_points)
        if self.velocities is None:
            return X, dX
        V, _ = lagrange_interpolate(self.times, self.velocities, t, self.n_points)
        return X, V


def quaternion_to_rotation(q, scalar_first=True):
    """Rotation matrices (N, 3, 3) of quaternions q (N, 4) and dR/dq (N, 3, 3, 4).

    Active sense: R v = q v q* for the unit quaternion q / |q| (so R = M(q) / |q|^2 with M the
    homogeneous quadratic form, valid for any non-zero q). Components are (w, x, y, z) with
    `scalar_first`, else (x, y, z, w); dR/dq is w.r.t. the components in the given order."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    w, x, y, z = q.T if scalar_first else q[:, [3, 0, 1, 2]].T
    M = np.empty(q.shape[:1] + (3, 3))
    M[:, 0, 0] = w * w + x * x - y * y - z * z
    M[:, 0, 1] = 2 * (x * y - w * z)
    M[:, 0, 2] = 2 * (x * z + w * y)
    M[:, 1, 0] = 2 * (x * y + w * z)
    M[:, 1, 1] = w * w - x * x + y * y - z * z
    M[:, 1, 2] = 2 * (y * z - w * x)
    M[:, 2, 0] = 2 * (x * z - w * y)
    M[:, 2, 1] = 2 * (y * z + w * x)
    M[:, 2, 2] = w * w - x * x - y * y + z * z
    # dM / d(w, x, y, z)
    dM = np.empty(q.shape[:1] + (3, 3, 4))
    dM[:, :, :, 0] = 2 * np.stack([np.stack([w, -z, y], -1), np.stack([z, w, -x], -1), np.stack([-y, x, w], -1)], 1)
    dM[:, :, :, 1] = 2 * np.stack([np.stack([x, y, z], -1), np.stack([y, -x, -w], -1), np.stack([z, w, -x], -1)], 1)
    dM[:, :, :, 2] = 2 * np.stack([np.stack([-y, x, w], -1), np.stack([x, y, z], -1), np.stack([-w, z, -y], -1)], 1)
    dM[:, :, :, 3] = 2 * np.stack([np.stack([-z, -w, x], -1), np.stack([w, -z, y], -1), np.stack([x, y, z], -1)], 1)
    n2 = np.sum(q * q, axis=1)
    if np.any(n2 <= 0):
        raise ValueError("zero quaternion")
    R = M / n2[:, None, None]
    qc = np.stack([w, x, y, z], -1)                  # (w, x, y, z) order for the norm derivative
    dR = dM / n2[:, None, None, None] - M[..., None] * (2 * qc / (n2 * n2)[:, None])[:, None, None, :]
    return R, (dR if scalar_first else dR[..., [1, 2, 3, 0]])   # back to the components' order


def _rotation_and_rate(q, dq_dt, scalar_first):
    R, dR_dq = quaternion_to_rotation(q, scalar_first)
    return R, np.einsum("nijk,nk->nij", dR_dq, dq_dt)


class QuaternionPolynomialAttitude:
    """Body -> ECEF rotation from quaternion components that are polynomials of the
    normalised time s = (t - offset) / scale: q_i(t) = sum_k c_ik s^k; `coefficients` (4, K)
    in the component order of the file (`scalar_first` tells where the scalar is)."""

    def __init__(self, coefficients, offset, scale, scalar_first=True):
        self.coefficients = np.asarray(coefficients, dtype=float)
        if self.coefficients.ndim != 2 or self.coefficients.shape[0] != 4:
            raise ValueError("quaternion polynomial: need 4 rows of coefficients")
        if scale == 0:
            raise ValueError("quaternion polynomial: zero time scale")
        self.offset, self.scale, self.scalar_first = float(offset), float(scale), scalar_first

    def quaternion(self, t):
        s = (np.atleast_1d(np.asarray(t, dtype=float)) - self.offset) / self.scale
        K = self.coefficients.shape[1]
        powers = s[:, None] ** np.arange(K)[None, :]
        dpowers = np.zeros_like(powers)
        dpowers[:, 1:] = np.arange(1, K)[None, :] * s[:, None] ** np.arange(K - 1)[None, :]
        return powers @ self.coefficients.T, dpowers @ self.coefficients.T / self.scale

    def rotation(self, t):
        q, dq = self.quaternion(t)
        return _rotation_and_rate(q, dq, self.scalar_first)


class QuaternionSampleAttitude:
    """Body -> ECEF rotation from sampled quaternions (M, 4): component-wise Lagrange
    interpolation on `n_points` samples after making consecutive samples share a hemisphere
    (q and -q are the same rotation); normalised through ``quaternion_to_rotation``."""

    def __init__(self, times, quaternions, scalar_first=True, n_points=2):
        self.times = _check_times(times, "attitude")
        q = np.asarray(quaternions, dtype=float).reshape(-1, 4).copy()
        if q.shape[0] != self.times.size:
            raise ValueError("attitude: times and quaternions differ in length")
        for i in range(1, q.shape[0]):
            if np.dot(q[i], q[i - 1]) < 0:
                q[i] = -q[i]
        self.quaternions, self.scalar_first, self.n_points = q, scalar_first, int(n_points)

    def rotation(self, t):
        q, dq = lagrange_interpolate(self.times, self.quaternions, t, self.n_points)
        return _rotation_and_rate(q, dq, self.scalar_first)


class AngleSampleAttitude:
    """Three attitude angles sampled at `times` (M, 3), Lagrange-interpolated on `n_points`
    samples (2 = linear), composed by ``compose(angles (N, 3)) -> (R (N,3,3), dR/dangles
    (N,3,3,3))``. ``rotation(t)`` gives that rotation (whatever frame it is relative to)."""

    def __init__(self, times, angles, compose, n_points=2):
        self.times = _check_times(times, "attitude angles")
        self.angles = np.asarray(angles, dtype=float).reshape(-1, 3)
        if self.angles.shape[0] != self.times.size:
            raise ValueError("attitude angles: times and angles differ in length")
        self.compose, self.n_points = compose, int(n_points)

    def rotation(self, t):
        a, da = lagrange_interpolate(self.times, self.angles, t, self.n_points)
        R, dR_da = self.compose(a)
        return R, np.einsum("nijk,nk->nij", dR_da, da)


def orbital_frame(X, V):
    """Orbital frame (N, 3, 3) of ECEF states, columns (x_o, y_o, z_o) in ECEF:
    z_o = X / |X| (radial, up), x_o = V x z_o / |V x z_o|, y_o = z_o x x_o (~ along track).
    This is the SPOT 1-5 local orbital frame (SPOT geometry handbook)."""
    z = X / np.linalg.norm(X, axis=1, keepdims=True)
    x = np.cross(V, z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


class OrbitalFrameAttitude:
    """Body -> ECEF rotation R = orbital_frame(X(t), V(t)) @ A(t), with A from `relative`
    (an attitude piece giving body -> orbital frame) and X, V from `ephemeris` as given
    (ECEF velocity, no inertial correction). dR/dt: the orbital frame's rate by central
    differences over +-h seconds, A's rate analytic."""

    def __init__(self, ephemeris, relative, h=1e-3):
        self.ephemeris, self.relative, self.h = ephemeris, relative, float(h)

    def frame(self, t):
        X, V = self.ephemeris.state(t)
        return orbital_frame(X, V)

    def rotation(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        O = self.frame(t)
        dO = (self.frame(t + self.h) - self.frame(t - self.h)) / (2 * self.h)
        A, dA = self.relative.rotation(t)
        return O @ A, dO @ A + O @ dA


def aberration_rotation(R, V, f=1.0):
    """Per-line correction for velocity aberration (first order in |V|/c), as a rotation
    applied in the camera frame: R_true = R @ Q (N, 3, 3).

    A camera moving with velocity V relative to the ground sees a ground point displaced
    towards its motion: apparent direction ~ true + V/c (projected). In camera coordinates
    the true ray is the apparent one minus f * beta_c (beta_c = R^T V / c), which is an image
    shift (-f beta_x, -f beta_y) plus a scale 1 - beta_z; Q is the small rotation giving that
    shift (rotation and shift differ only at O(beta * field angle^2)). The scale part is left
    to the interior (``aberration_scale``)."""
    beta = np.einsum("nji,nj->ni", R, V) / C_LIGHT   # camera-frame beta
    # the ray (x, y, -f) must become (x - f bx, y - f by, -f): a rotation by angles
    # (about x: -by, about y: +bx) to first order
    ax, ay = -beta[:, 1], beta[:, 0]
    Q = np.zeros(R.shape)
    Q[:, 0, 0] = Q[:, 1, 1] = Q[:, 2, 2] = 1.0
    Q[:, 0, 2], Q[:, 2, 0] = ay, -ay
    Q[:, 1, 2], Q[:, 2, 1] = -ax, ax
    # orthonormalise (second order)
    U, _, Vt = np.linalg.svd(Q)
    return U @ Vt


class MetadataPlatform:
    """Parameter-free platform of a vendor product: X_S(t) from `ephemeris`, R(t) =
    attitude(t) @ camera_to_body (camera -> ECEF), t = t_first + tau.

    `camera_to_body` (3, 3) maps pbcal's camera frame (ray along (x_c, y_c, -f)) to the
    vendor's sensor/body frame. With `aberration` the rotation also carries the per-line
    velocity-aberration correction (``aberration_rotation``, velocity from the ephemeris)."""

    frame = ECEF
    blocks = {}

    def __init__(self, name, ephemeris, attitude, t_first, camera_to_body=None, aberration=False, h=1e-3):
        self.name, self.ephemeris, self.attitude = name, ephemeris, attitude
        self.t_first = float(t_first)
        self.camera_to_body = np.eye(3) if camera_to_body is None else np.asarray(camera_to_body, dtype=float)
        if self.camera_to_body.shape != (3, 3) or not np.allclose(
                self.camera_to_body @ self.camera_to_body.T, np.eye(3), atol=1e-9) or np.linalg.det(self.camera_to_body) < 0:
            raise ValueError(f"{name}: camera_to_body must be a proper rotation matrix")
        self.aberration, self.h = bool(aberration), float(h)

    def time(self, tau):
        return self.t_first + np.atleast_1d(np.asarray(tau, dtype=float))

    def _rotation(self, t, V=None):
        Rb, dRb = self.attitude.rotation(t)
        R, dR = Rb @ self.camera_to_body, dRb @ self.camera_to_body
        if self.aberration:
            Q = aberration_rotation(R, V)
            R, dR = R @ Q, dR @ Q      # Q's own rate (~1e-8 of R's) is neglected
        return R, dR

    def exterior(self, state, tau):
        t = self.time(tau)
        X, V = self.ephemeris.state(t)
        R, dR = self._rotation(t, V)
        return Exterior(X, R, V, dR)
