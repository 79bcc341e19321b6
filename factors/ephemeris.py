"""Parameter-free platform pieces built from vendor metadata: interpolated ephemeris and
attitude, composed into an ``Exterior`` (the same interface as the platform models).

Times are float seconds on the product's own time scale (usually UTC) counted from an origin
the reader chooses; ``MetadataPlatform`` turns pbcal's tau (seconds from the first image
line) into that time: t = t_first + tau. Put the origin at (or near) the first line: with
seconds of the day (~1e5 s) the float resolution of t (~1e-11 s, ~0.1 um of orbit) shows as
~5e-8 px jitter, more than ImageModel.ground_to_image's 1e-8 px tolerance.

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
- ``aberration_rotation`` / ``refraction_rotation``: per-line small rotations for velocity
  aberration (with light time) and atmospheric refraction (DigitalGlobe products).
- ``MetadataPlatform``: projection centre + camera rotation R (camera -> ECEF) =
  R_body(t) @ camera_to_body, optionally with those corrections; ``blocks`` is empty.
- ``CorrectedPlatform``: a reference platform (the vendor's) with estimable corrections:
  attitude bias and drift about the camera axes and a line-time offset (blocks
  ATTITUDE_CORRECTION, TIME_OFFSET), analytic Jacobians.
- ``FrozenPlatform``: a platform held at a fixed state, parameter-free.

Every attitude piece has ``rotation(t) -> (R (N, 3, 3), dR/dt (N, 3, 3))``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Protocol, cast

import numpy as np
import numpy.typing as npt

from .constants import C_LIGHT, COLUMN_HEIGHT, OMEGA_E, REFRACTIVITY
from .quaternion import quaternion_to_rotation
from .exterior import Exterior, Rates
from .frames import ecef_to_geodetic, ellipsoid_normal, intersect_height
from .platforms import Platform
from .rotation import rotation_zyx_with_derivatives

ECEF = "ecef"              # same value as platform_models.ECEF


def lagrange_weights(nodes: np.ndarray, t: npt.ArrayLike,
                     n_points: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


def lagrange_interpolate(nodes: np.ndarray, values: np.ndarray, t: npt.ArrayLike,
                         n_points: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Values (N, d) and time derivatives (N, d) of samples `values` (M, d) at times t."""
    values = np.asarray(values, dtype=float)
    start, w, dw = lagrange_weights(nodes, t, n_points)
    idx = start[:, None] + np.arange(w.shape[1])[None, :]
    y = values[idx]                                  # (N, n, d)
    return np.einsum("nk,nkd->nd", w, y), np.einsum("nk,nkd->nd", dw, y)


def _check_times(times: npt.ArrayLike, what: str) -> np.ndarray:
    times = np.asarray(times, dtype=float)
    if times.ndim != 1 or times.size < 2:
        raise ValueError(f"{what}: need at least 2 samples")
    if np.any(np.diff(times) <= 0):
        raise ValueError(f"{what}: sample times must increase strictly")
    return times


class LagrangeEphemeris:
    """ECEF positions (and velocities) sampled at `times`, Lagrange-interpolated on
    `n_points` samples.

    ``state(t)`` gives the position (N, 3) and its time derivative (the derivative of the
    position interpolant: the Earth-fixed rate of the projection centre). ``velocity(t)``
    gives the interpolated velocity *samples as given* (vendors differ: Pleiades' are
    inertial velocities in ECEF axes, dX/dt + omega_E x X), or dX/dt when there are none."""

    def __init__(self, times: npt.ArrayLike, positions: npt.ArrayLike, velocities: npt.ArrayLike | None = None,
                 n_points: int = 8) -> None:
        self.times = _check_times(times, "ephemeris")
        self.positions = np.asarray(positions, dtype=float).reshape(-1, 3)
        self.velocities = None if velocities is None else np.asarray(velocities, dtype=float).reshape(-1, 3)
        if self.positions.shape[0] != self.times.size or (
                self.velocities is not None and self.velocities.shape[0] != self.times.size):
            raise ValueError("ephemeris: times, positions and velocities differ in length")
        self.n_points = int(n_points)

    @property
    def span(self) -> tuple[float, float]:
        return float(self.times[0]), float(self.times[-1])

    def state(self, t: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return lagrange_interpolate(self.times, self.positions, t, self.n_points)

    def velocity(self, t: npt.ArrayLike) -> np.ndarray:
        if self.velocities is None:
            return self.state(t)[1]
        return lagrange_interpolate(self.times, self.velocities, t, self.n_points)[0]


def _rotation_and_rate(q: np.ndarray, dq_dt: np.ndarray, scalar_first: bool) -> tuple[np.ndarray, np.ndarray]:
    R, dR_dq = quaternion_to_rotation(q, scalar_first)
    return R, np.einsum("nijk,nk->nij", dR_dq, dq_dt)


class AttitudePiece(Protocol):
    """What MetadataPlatform and OrbitalFrameAttitude read of an attitude: the rotation at
    times t (N,) and its time derivative, (N, 3, 3) each."""

    def rotation(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class QuaternionPolynomialAttitude:
    """Body -> ECEF rotation from quaternion components that are polynomials of the
    normalised time s = (t - offset) / scale: q_i(t) = sum_k c_ik s^k; `coefficients` (4, K)
    in the component order of the file (`scalar_first` tells where the scalar is)."""

    def __init__(self, coefficients: npt.ArrayLike, offset: float, scale: float, scalar_first: bool = True) -> None:
        self.coefficients = np.asarray(coefficients, dtype=float)
        if self.coefficients.ndim != 2 or self.coefficients.shape[0] != 4:
            raise ValueError("quaternion polynomial: need 4 rows of coefficients")
        if scale == 0:
            raise ValueError("quaternion polynomial: zero time scale")
        self.offset, self.scale, self.scalar_first = float(offset), float(scale), scalar_first

    def quaternion(self, t: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Quaternions (N, 4) at times t and their time derivatives (N, 4)."""
        s = (np.atleast_1d(np.asarray(t, dtype=float)) - self.offset) / self.scale
        K = self.coefficients.shape[1]
        powers = s[:, None] ** np.arange(K)[None, :]
        dpowers = np.zeros_like(powers)
        dpowers[:, 1:] = np.arange(1, K)[None, :] * s[:, None] ** np.arange(K - 1)[None, :]
        return powers @ self.coefficients.T, dpowers @ self.coefficients.T / self.scale

    def rotation(self, t: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        q, dq = self.quaternion(t)
        return _rotation_and_rate(q, dq, self.scalar_first)


class QuaternionSampleAttitude:
    """Body -> ECEF rotation from sampled quaternions (M, 4): component-wise Lagrange
    interpolation on `n_points` samples after making consecutive samples share a hemisphere
    (q and -q are the same rotation); normalised through ``quaternion_to_rotation``."""

    def __init__(self, times: npt.ArrayLike, quaternions: npt.ArrayLike, scalar_first: bool = True,
                 n_points: int = 2) -> None:
        self.times = _check_times(times, "attitude")
        q = np.asarray(quaternions, dtype=float).reshape(-1, 4).copy()
        if q.shape[0] != self.times.size:
            raise ValueError("attitude: times and quaternions differ in length")
        for i in range(1, q.shape[0]):
            if np.dot(q[i], q[i - 1]) < 0:
                q[i] = -q[i]
        self.quaternions, self.scalar_first, self.n_points = q, scalar_first, int(n_points)

    def rotation(self, t: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        q, dq = lagrange_interpolate(self.times, self.quaternions, t, self.n_points)
        return _rotation_and_rate(q, dq, self.scalar_first)


class AngleSampleAttitude:
    """Three attitude angles sampled at `times` (M, 3), Lagrange-interpolated on `n_points`
    samples (2 = linear), composed by ``compose(angles (N, 3)) -> (R (N,3,3), dR/dangles
    (N,3,3,3))``. ``rotation(t)`` gives that rotation (whatever frame it is relative to)."""

    def __init__(self, times: npt.ArrayLike, angles: npt.ArrayLike,
                 compose: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], n_points: int = 2) -> None:
        self.times = _check_times(times, "attitude angles")
        self.angles = np.asarray(angles, dtype=float).reshape(-1, 3)
        if self.angles.shape[0] != self.times.size:
            raise ValueError("attitude angles: times and angles differ in length")
        self.compose, self.n_points = compose, int(n_points)

    def rotation(self, t: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        a, da = lagrange_interpolate(self.times, self.angles, t, self.n_points)
        R, dR_da = self.compose(a)
        return R, np.einsum("nijk,nk->nij", dR_da, da)


def orbital_frame(X: np.ndarray, V: np.ndarray) -> np.ndarray:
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

    def __init__(self, ephemeris: LagrangeEphemeris, relative: AttitudePiece, h: float = 1e-3) -> None:
        self.ephemeris, self.relative, self.h = ephemeris, relative, float(h)

    def frame(self, t: np.ndarray) -> np.ndarray:
        """The orbital frame (N, 3, 3) at times t."""
        X, _ = self.ephemeris.state(t)
        return orbital_frame(X, self.ephemeris.velocity(t))

    def rotation(self, t: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        O = self.frame(t)
        dO = (self.frame(t + self.h) - self.frame(t - self.h)) / (2 * self.h)
        A, dA = self.relative.rotation(t)
        return O @ A, dO @ A + O @ dA


def aberration_velocity(XS: np.ndarray, V: np.ndarray, R: np.ndarray, radius: float = 6371000.0,
                        light_time: bool = True) -> np.ndarray:
    """Effective velocity (N, 3) whose beta = v / c turns true rays into apparent ones:
    V (ECEF) plus, with `light_time`, omega_E x (S - G) for the Earth's rotation while the
    light travels from the ground point G to the camera S (G: the boresight -z_c meets a
    sphere of `radius`; its error hardly matters: the term is ~1% of V)."""
    if not light_time:
        return V
    d = -R[:, :, 2]                                   # boresight (camera -z) in ECEF
    b = np.sum(XS * d, -1)
    disc = b * b - (np.sum(XS * XS, -1) - radius * radius)
    rng = -b - np.sqrt(np.maximum(disc, 0.0))
    SG = -rng[:, None] * d
    return V + np.cross(np.array([0.0, 0.0, OMEGA_E]), SG)


def aberration_rotation(R: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Per-line correction for velocity aberration (first order in |V|/c) as a rotation in
    the camera frame: R_true = R @ Q (N, 3, 3).

    A camera moving with velocity V relative to the ground sees a ground point displaced
    towards its motion: apparent direction = true + beta_perp, beta = V / c. In camera
    coordinates (beta_c = R^T V / c) the true ray is the apparent one (x, y, -f) minus
    f beta_c: an image shift (-f beta_x, -f beta_y) and a scale 1 / (1 + beta_z). Q is the
    small rotation giving that shift (a rotation and a shift differ at O(beta theta^2), theta
    the field angle); the scale (O(beta_z theta)) is not in Q."""
    beta = np.einsum("nji,nj->ni", R, V) / C_LIGHT   # camera-frame beta
    # Q = I + [w]x with w x (0, 0, -1) = -(beta_x, beta_y, 0): w = (-beta_y, beta_x, 0)
    wx, wy = -beta[:, 1], beta[:, 0]
    Q = np.zeros(R.shape)
    Q[:, 0, 0] = Q[:, 1, 1] = Q[:, 2, 2] = 1.0
    Q[:, 0, 2], Q[:, 2, 0] = wy, -wy
    Q[:, 1, 2], Q[:, 2, 1] = -wx, wx
    U, _, Vt = np.linalg.svd(Q)                       # nearest rotation (second order)
    return U @ Vt


def _small_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotations (N, 3, 3) taking unit vectors a to unit vectors b about a x b (Rodrigues)."""
    v = np.cross(a, b)
    s = np.linalg.norm(v, axis=-1)
    c = np.sum(a * b, -1)
    k = v / np.maximum(s, 1e-300)[:, None]
    K = np.zeros(a.shape[:1] + (3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    return np.eye(3) + s[:, None, None] * K + (1 - c)[:, None, None] * (K @ K)


def refraction_rotation(XS: np.ndarray, R: np.ndarray, height: float,
                        refractivity: float = REFRACTIVITY) -> np.ndarray:
    """Per-line correction for atmospheric refraction as a rotation in ECEF: R_true = Q @ R.

    The boresight (-z_c) of each line is intersected with the ellipsoidal `height`; there, for
    zenith angle z, a plane-layered atmosphere bends the ray so that it lands closer to the
    nadir by  D = tan z sec^2 z * integral (n - 1) dh  (Snell: n sin z = const, to first order
    in n - 1), the integral above the height being refractivity * COLUMN_HEIGHT * p(h) / p0
    (hydrostatic, standard-atmosphere pressure). Q turns the straight ray onto that point.
    The same rotation is used for the whole line: the field-angle variation of D is left out
    (~4 % of D per degree), as is the height variation off `height` (~12 % per km)."""
    d0 = -R[:, :, 2]
    G = intersect_height(XS, d0, height)
    lon, lat, _ = ecef_to_geodetic(G)
    n = ellipsoid_normal(lon, lat)
    cz = np.clip(np.sum(n * -d0, -1), 1e-3, 1.0)
    tz = np.sqrt(1.0 - cz * cz) / cz
    p_ratio = (1.0 - 2.25577e-5 * height) ** 5.25588
    D = tz / (cz * cz) * refractivity * COLUMN_HEIGHT * p_ratio
    SG = XS - G
    t = SG - np.sum(SG * n, -1)[:, None] * n            # horizontal, towards the nadir
    t /= np.maximum(np.linalg.norm(t, axis=-1, keepdims=True), 1e-300)
    d1 = G + D[:, None] * t - XS
    d1 /= np.linalg.norm(d1, axis=-1, keepdims=True)
    return _small_rotation(d0, d1)


class MetadataPlatform:
    """Parameter-free platform of a vendor product: X_S(t) from `ephemeris`, R(t) =
    attitude(t) @ camera_to_body (camera -> ECEF), t = t_first + tau.

    `camera_to_body` (3, 3) maps pbcal's camera frame (ray along (x_c, y_c, -f)) to the
    vendor's sensor/body frame. With `aberration` the rotation also carries the per-line
    velocity-aberration correction (``aberration_rotation`` with the Earth-fixed velocity
    of the ephemeris, plus the light-time term of ``aberration_velocity`` if `light_time`);
    with `refraction_height` (m) also the atmospheric refraction of rays reaching that
    ellipsoidal height (``refraction_rotation``)."""

    frame = ECEF
    blocks: dict[str, tuple[str, ...]] = {}
    fixed_attitude: tuple[str, ...] = ()

    def __init__(self, name: str, ephemeris: LagrangeEphemeris, attitude: AttitudePiece, t_first: float,
                 camera_to_body: npt.ArrayLike | None = None, aberration: bool = False, light_time: bool = True,
                 refraction_height: float | None = None) -> None:
        self.name, self.ephemeris, self.attitude = name, ephemeris, attitude
        self.t_first = float(t_first)
        self.camera_to_body = np.eye(3) if camera_to_body is None else np.asarray(camera_to_body, dtype=float)
        if self.camera_to_body.shape != (3, 3) or not np.allclose(
                self.camera_to_body @ self.camera_to_body.T, np.eye(3), atol=1e-9) or np.linalg.det(self.camera_to_body) < 0:
            raise ValueError(f"{name}: camera_to_body must be a proper rotation matrix")
        self.aberration, self.light_time = bool(aberration), bool(light_time)
        self.refraction_height = None if refraction_height is None else float(refraction_height)

    def time(self, tau: npt.ArrayLike) -> np.ndarray:
        """Times t = t_first + tau (N,) of the ephemeris and attitude."""
        return self.t_first + np.atleast_1d(np.asarray(tau, dtype=float))

    def exterior(self, state: Mapping[str, np.ndarray], tau: np.ndarray) -> Exterior:
        t = self.time(tau)
        X, V = self.ephemeris.state(t)
        Rb, dRb = self.attitude.rotation(t)
        R, dR = Rb @ self.camera_to_body, dRb @ self.camera_to_body
        if self.aberration:
            Q = aberration_rotation(R, aberration_velocity(X, V, R, light_time=self.light_time))
            R, dR = R @ Q, dR @ Q      # Q's own rate (~1e-8 of R's) is neglected
        if self.refraction_height is not None:
            Q = refraction_rotation(X, R, self.refraction_height)
            R, dR = Q @ R, Q @ dR      # likewise
        return Exterior(X, R, V, dR)


ATTITUDE_CORRECTION, TIME_OFFSET = "attitude_correction", "time_offset"
ATTITUDE_CORRECTION_NAMES = ("roll", "pitch", "yaw", "roll_rate", "pitch_rate", "yaw_rate")


class CorrectedPlatform:
    """A vendor platform (the reference, e.g. ``MetadataPlatform``) with correction blocks:

        t'      = t_first + tau + dt                                  (line-time offset)
        a(tau)  = bias + rate * (tau - tau_ref)        a = (roll, pitch, yaw) [rad]
        Q(tau)  = R_Z(yaw) R_Y(pitch) R_X(roll)         (active, about the camera axes
                                                         x_c along track, y_c across, z_c)
        X_S     = X_ref(tau + dt),   R = R_ref(tau + dt) @ Q(tau)     (camera -> object)

    Blocks (``state[role]``): ATTITUDE_CORRECTION = (roll, pitch, yaw [rad], roll_rate,
    pitch_rate, yaw_rate [rad/s]), TIME_OFFSET = (dt [s]). tau_ref (s from the first line,
    default 0) is the epoch of the biases: put it at the scene centre to decorrelate bias
    and rate. The drift acts on the nominal line time tau (not tau + dt), so dt enters only
    through the reference: d X_S / d dt = dX_ref/dtau, d R / d dt = dR_ref/dtau Q. Both
    Jacobians are analytic (exact when the reference's own rates are: the aberration and
    refraction rotations' rates are neglected by ``MetadataPlatform``)."""

    blocks: dict[str, tuple[str, ...]] = {ATTITUDE_CORRECTION: ATTITUDE_CORRECTION_NAMES, TIME_OFFSET: ("dt",)}
    fixed_attitude: tuple[str, ...] = ()

    def __init__(self, reference: Platform, tau_ref: float = 0.0) -> None:
        self.reference, self.tau_ref = reference, float(tau_ref)
        self.name = f"{reference.name}+corrections"
        self.frame = reference.frame

    def _block(self, state: Mapping[str, np.ndarray], role: str) -> np.ndarray:
        if role not in state:
            raise ValueError(f"{self.name}: state has no {role} block (parameters {', '.join(self.blocks[role])})")
        p = np.asarray(state[role], dtype=float).reshape(-1)
        if p.size != len(self.blocks[role]):
            raise ValueError(f"{self.name}: {role} block has {p.size} values, expected "
                             f"{len(self.blocks[role])} ({', '.join(self.blocks[role])})")
        return p

    def exterior(self, state: Mapping[str, np.ndarray], tau: np.ndarray) -> Exterior:
        tau = np.atleast_1d(np.asarray(tau, dtype=float))
        p = self._block(state, ATTITUDE_CORRECTION)
        dt = self._block(state, TIME_OFFSET)[0]
        ref = self.reference.exterior({}, tau + dt)
        s = tau - self.tau_ref
        ang = p[None, :3] + s[:, None] * p[None, 3:]
        Q, dQ = rotation_zyx_with_derivatives(ang[:, 0], ang[:, 1], ang[:, 2])   # dQ: (N, 3, 3, 3)
        R = ref.R @ Q
        RdQ = np.einsum("nij,njkl->nikl", ref.R, dQ)
        dR_dp = np.concatenate([RdQ, RdQ * s[:, None, None, None]], axis=-1)
        dRref_Q = ref.dR_dtau @ Q
        dR_dtau = dRref_Q + np.einsum("nijk,k->nij", RdQ, p[3:])
        jac: dict[str, tuple[np.ndarray | None, np.ndarray | None] | Rates] = {
            ATTITUDE_CORRECTION: (None, dR_dp), TIME_OFFSET: (cast(np.ndarray, ref.dXS_dtau)[..., None], dRref_Q[..., None])}
        return Exterior(ref.XS, R, ref.dXS_dtau, dR_dtau, jac)


class FrozenPlatform:
    """A platform evaluated at a fixed `state`, seen as parameter-free (no blocks): e.g. a
    vendor attitude deliberately perturbed by a known CorrectedPlatform state."""

    blocks: dict[str, tuple[str, ...]] = {}
    fixed_attitude: tuple[str, ...] = ()

    def __init__(self, platform: Platform, state: Mapping[str, np.ndarray]) -> None:
        self.platform, self.state = platform, dict(state)
        self.name, self.frame = f"{platform.name}(frozen)", platform.frame

    def exterior(self, state: Mapping[str, np.ndarray], tau: np.ndarray) -> Exterior:
        ext = self.platform.exterior(self.state, tau)
        return Exterior(ext.XS, ext.R, ext.dXS_dtau, ext.dR_dtau)
