"""High-frequency attitude (jitter): a time series of roll, pitch, yaw corrections composed
onto any platform's camera rotation, its prior from a power spectral density, and the
design check of a knot spacing.

Model. For an image line at time tau (seconds from the first line) the corrected camera
rotation is

    R'(tau) = R(tau) Q(delta(tau)),     Q = R_Z(yaw) R_Y(pitch) R_X(roll)   (camera axes)

with R(tau) the platform's own rotation (a position-rotation or orbit-attitude model, an
orbit-arc view, a vendor product's attitude with its corrections: ``JitteredPlatform``
wraps any of them) and delta = (roll, pitch, yaw) a uniform cubic B-spline over knots
every Delta_k seconds:

    delta(tau) = sum_{s=0..3} B_s(u) c_{i+s},   i = floor((tau - tau_a) / Delta_k),
    u = (tau - tau_a) / Delta_k - i,
    B_0 = (1-u)^3/6,  B_1 = (3u^3 - 6u^2 + 4)/6,  B_2 = (-3u^3 + 3u^2 + 3u + 1)/6,  B_3 = u^3/6.

Each knot c_k (3 angles, rad) is one variable. Why a cubic B-spline and not a linear
interpolant: it is C^2, so the line rate d(x, y)/dL that ground-to-image's Newton uses is
continuous (a linear interpolant has a rate jump at every knot), and its transfer function
is sinc^4(f Delta_k) instead of sinc^2, so a sinusoid between knots is represented with
far smaller spectral images; the price is 4 knots per observation instead of 2.

Jacobians (sensor_model.residuals, exterior.Rates): with [omega_a]x = Q^T dQ/d delta_a the
camera-frame rates of the corrected rotation, dR'/d c_{i+s, a} = R' [omega_a]x B_s(u); a base
block's dR/dp becomes dR/dp Q, and its camera-frame rates omega become Q^T omega.

Prior (``GaussMarkovPSD``). The jitter is taken as a stationary first-order Gauss-Markov
process per axis with the stated one-sided power spectral density

    S(f) = S_0 / (1 + (f / f_c)^2)          [rad^2/Hz],  f_c the jitter band's corner,

whose autocovariance is sigma^2 exp(-|t| / T) with T = 1 / (2 pi f_c) and

    sigma^2 = integral_0^inf S(f) df = pi S_0 f_c / 2.

Sampled at the knot spacing Delta_k this process is exactly AR(1) (discrete-time):

    c_{k+1} = phi c_k + w_k,   phi = exp(-2 pi f_c Delta_k),   var(w_k) = sigma^2 (1 - phi^2),
    c_0 ~ N(0, sigma^2),

so the priors are one unary factor on the first knot and one factor between each pair of
neighbouring knots, (c_{k+1} - phi c_k) / sqrt(var w) (random-walk-like for
f_c Delta_k << 1, bounded power sigma^2 through phi < 1). The knot coefficients are
treated as the samples of the process (the B-spline value at a knot is the local mean
(c_{k-1} + 4 c_k + c_{k+1}) / 6).

Design check (``check_design``): a knot spacing is refused when
1. it cannot resolve the jitter band: Delta_k > 1 / (2 f_c) (Nyquist);
2. the observations cannot see the band or the knots: parallax observations at along-track
   time separation dt measure delta(t + dt) - delta(t), transfer 2 |sin(pi f dt)|, zero at
   f = 1/dt; the knots must not resolve that blind frequency (Delta_k > dt / 2, else
   knot combinations at 1/dt are fixed by the prior alone), and the band must stay below
   the Nyquist rate 1 / (2 dt) of the smallest separation observed;
3. a knot interval holds fewer observations of parallax pairs than the unknowns each
   knot adds (its estimated axes).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np
import numpy.typing as npt

from .exterior import Exterior, Need, Rates, TakesNeed
from .parameters import FIXED, FREE, ParameterBlock
from .platforms import Platform
from .rotation import rotation_zyx_with_derivatives

JITTER = "jitter"
ANGLES = ("roll", "pitch", "yaw")
UNITS = ("rad",) * 3
MAX_KNOTS = 100000            # per image (keys.KNOTS_PER_IMAGE)


def axes_problem(axes: object) -> str | None:
    """Why `axes` is not a list naming some of ANGLES once each (None when it is)."""
    ok = isinstance(axes, list) and axes and all(isinstance(a, str) and a in ANGLES for a in axes) \
        and len(set(axes)) == len(axes)
    return None if ok else f"must name some of {', '.join(ANGLES)} once each, got {axes!r}"


class JitterDesignError(ValueError):
    """A jitter design the observations cannot support (bad input: the message names why)."""


def bspline_weights(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cubic uniform B-spline weights B_s(u) (N, 4) and their u-derivatives (N, 4)."""
    u = np.asarray(u, dtype=float)
    v = 1.0 - u
    B = np.stack([v ** 3, 3 * u ** 3 - 6 * u ** 2 + 4, -3 * u ** 3 + 3 * u ** 2 + 3 * u + 1, u ** 3], -1) / 6.0
    dB = np.stack([-v ** 2, 3 * u ** 2 - 4 * u, -3 * u ** 2 + 2 * u + 1, u ** 2], -1) / 2.0
    return B, dB


@dataclass(frozen=True)
class AttitudeSpline:
    """Cubic B-spline of (roll, pitch, yaw) corrections over tau in [tau_a, tau_b], knots
    every `spacing` seconds; reads the knots from state[JITTER] (n_knots, 3)."""

    tau_a: float
    spacing: float
    n_knots: int

    @classmethod
    def covering(cls, tau_a: float, tau_b: float, spacing: float) -> AttitudeSpline:
        """Knots over [tau_a, tau_b] (the span of an image's parallax pairs) every `spacing`
        s or slightly less: the span is divided into ceil(span / spacing) equal intervals."""
        if not (np.isfinite(spacing) and spacing > 0):
            raise JitterDesignError(f"jitter knot spacing must be a positive number of seconds, got {spacing}")
        lo, hi = min(tau_a, tau_b), max(tau_a, tau_b)
        n_seg = max(1.0, np.ceil((hi - lo) / spacing - 1e-9))
        if n_seg + 3 > MAX_KNOTS:
            raise JitterDesignError(f"jitter knots every {spacing:g} s over {hi - lo:g} s make {n_seg + 3:.6g} knots, "
                                    f"more than {MAX_KNOTS}")
        n_seg = int(n_seg)
        return cls(float(lo), float((hi - lo) / n_seg) if hi > lo else float(spacing), n_seg + 3)

    def knot_times(self) -> np.ndarray:
        """tau of each knot's peak, tau_a + (k - 1) spacing."""
        return self.tau_a + (np.arange(self.n_knots) - 1.0) * self.spacing

    def support(self, tau: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First knot index i (N,), weights B (N, 4) and d B / d tau (N, 4) at tau. Outside
        the spline's span [tau_a, tau_a + (n - 3) spacing] the correction is held at its end
        value (rate 0): lines no parallax observation covers get no extrapolated jitter."""
        x = (np.asarray(tau, dtype=float) - self.tau_a) / self.spacing
        inside = (x >= 0) & (x <= self.n_knots - 3)
        x = np.clip(x, 0.0, self.n_knots - 3)
        i = np.minimum(np.floor(x).astype(int), self.n_knots - 4)
        B, dB = bspline_weights(x - i)
        return i, B, np.where(inside[:, None], dB, 0.0) / self.spacing

    def angles(self, state: Mapping[str, np.ndarray],
               tau: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """delta (N, 3), d delta / d tau (N, 3) and the knot weights (first knot, B)."""
        c = np.asarray(state[JITTER], dtype=float).reshape(self.n_knots, 3)
        i, B, dB = self.support(tau)
        idx = i[:, None] + np.arange(4)
        return np.einsum("ns,nsa->na", B, c[idx]), np.einsum("ns,nsa->na", dB, c[idx]), (i, B)

    def blocks(self, axes: Sequence[str] = ANGLES, values: npt.ArrayLike | None = None) -> list[ParameterBlock]:
        """One ParameterBlock (roll, pitch, yaw) per knot: the `axes` free, the others fixed
        at zero (e.g. yaw, whose jitter of one IFOV moves an image point by only its
        across-track distance from the centre times the angle: ~0.02 px at the CCD
        overlaps of a 14496-column line)."""
        unknown = set(axes) - set(ANGLES)
        if unknown or not axes:
            raise ValueError(f"jitter axes must be some of {', '.join(ANGLES)}, got {', '.join(axes) or 'none'}")
        v = np.zeros((self.n_knots, 3)) if values is None else np.asarray(values, dtype=float)
        modes = tuple(FREE if a in axes else FIXED for a in ANGLES)
        return [ParameterBlock(ANGLES, v[k], modes, units=UNITS) for k in range(self.n_knots)]

    def fit(self, delta_fn: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """Knots (n_knots, 3) of the least-squares spline of a function delta_fn(tau) -> (N, 3)
        sampled 16 times per knot interval over [tau_a, tau_a + (n - 3) spacing]."""
        tau = self.tau_a + np.linspace(0.0, (self.n_knots - 3) * self.spacing, 16 * (self.n_knots - 3) + 1)
        i, B, _ = self.support(tau)
        A = np.zeros((tau.size, self.n_knots))
        np.put_along_axis(A, i[:, None] + np.arange(4), B, axis=1)
        return np.linalg.lstsq(A, delta_fn(tau), rcond=None)[0]


@dataclass(frozen=True)
class HarmonicJitter:
    """Parameter-free jitter for simulation: delta(tau) = sum_m A_m sin(2 pi f_m tau + p_m),
    amplitudes (M, 3) [rad], frequencies (M,) [Hz], phases (M, 3) [rad]."""

    amplitudes: np.ndarray
    frequencies: np.ndarray
    phases: np.ndarray

    def value(self, tau: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """delta (N, 3) [rad] and d delta / d tau (N, 3) at tau."""
        tau = np.asarray(tau, dtype=float)
        w = 2 * np.pi * np.asarray(self.frequencies, dtype=float)
        arg = w[None, :, None] * tau[:, None, None] + np.asarray(self.phases)[None]
        A = np.asarray(self.amplitudes)[None]
        return np.sum(A * np.sin(arg), axis=1), np.sum(A * w[None, :, None] * np.cos(arg), axis=1)

    def angles(self, state: Mapping[str, np.ndarray], tau: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, None]:
        """delta, d delta / d tau as ``value`` and no knot weights (no parameters)."""
        d, dd = self.value(tau)
        return d, dd, None


class JitteredPlatform:
    """Any platform with the jitter correction composed onto its camera rotation (module
    docstring): R' = R Q(delta(tau)); X_S unchanged. `series`: AttitudeSpline (knots read
    from state[JITTER], Jacobian role JITTER: Rates over the 4 support knots, columns
    3 s + a) or HarmonicJitter (no parameters)."""

    def __init__(self, base: Platform, series: AttitudeSpline | HarmonicJitter) -> None:
        self.base, self.series = base, series
        self.name, self.frame, self.blocks = base.name, base.frame, base.blocks
        self.fixed_attitude = base.fixed_attitude
        self.takes_need = getattr(base, "takes_need", False)
        if hasattr(base, "trajectory"):
            self.trajectory = base.trajectory

    def exterior(self, state: Mapping[str, np.ndarray], tau: np.ndarray,
                 need: Need | None = None) -> Exterior:
        tau = np.asarray(tau, dtype=float)
        ext = (cast(TakesNeed, self.base).exterior(state, tau, need=need) if self.takes_need
               else self.base.exterior(state, tau))
        d, dd, weights = self.series.angles(state, tau)
        Q, dQ = rotation_zyx_with_derivatives(d[:, 0], d[:, 1], d[:, 2])
        R = ext.R @ Q
        dR_dtau = (None if ext.dR_dtau is None          # a restricted exterior (need) has no time derivatives
                   else ext.dR_dtau @ Q + ext.R @ np.einsum("nija,na->nij", dQ, dd))
        jac: dict[str, tuple[np.ndarray | None, np.ndarray | None] | Rates] = {}
        for role, entry in ext.jac.items():
            if isinstance(entry, Rates):
                jac[role] = Rates(entry.dXS, np.einsum("nji,njk->nik", Q, entry.omega), entry.ds_dp)
            else:
                dXS, dR = entry[:2]
                jac[role] = (dXS, None if dR is None else np.einsum("nijk,njl->nilk", dR, Q))
        if weights is not None:
            S = np.einsum("nji,njka->nika", Q, dQ)                # [omega_a]x = Q^T dQ/d delta_a
            omega = np.stack([S[:, 2, 1], S[:, 0, 2], S[:, 1, 0]], 1)   # (N, 3, 3): component, angle
            _, B = weights
            ds_dp = np.einsum("ns,ab->nasb", B, np.eye(3)).reshape(tau.size, 3, 12)
            jac[JITTER] = Rates(None, omega, ds_dp)
        return Exterior(ext.XS, R, ext.dXS_dtau, dR_dtau, jac)


@dataclass(frozen=True)
class GaussMarkovPSD:
    """The stated jitter PSD S(f) = S_0 / (1 + (f / f_c)^2) per axis (module docstring)."""

    level: float                  # S_0 [rad^2/Hz], one-sided
    corner_hz: float              # f_c [Hz], the upper edge of the jitter band to resolve

    def __post_init__(self) -> None:
        for name, v in (("PSD level", self.level), ("corner frequency", self.corner_hz)):
            if not (np.isfinite(v) and v > 0):
                raise JitterDesignError(f"jitter {name} must be a positive number, got {v}")

    @classmethod
    def with_sigma(cls, sigma: float, corner_hz: float) -> GaussMarkovPSD:
        """The PSD whose stationary sigma (rad) is `sigma`: S_0 = 2 sigma^2 / (pi f_c)."""
        return cls(2.0 * sigma ** 2 / (np.pi * corner_hz), corner_hz)

    @property
    def sigma(self) -> float:
        return float(np.sqrt(np.pi * self.level * self.corner_hz / 2.0))

    def ar1(self, spacing: float) -> tuple[float, float]:
        """(phi, sigma_w) of the knots' AR(1) at `spacing` s."""
        x = 2.0 * np.pi * self.corner_hz * spacing
        return float(np.exp(-x)), self.sigma * float(np.sqrt(-np.expm1(-2.0 * x)))    # 1 - phi^2, exact for small x

    def nyquist_spacing(self) -> float:
        """Largest knot spacing resolving the band: 1 / (2 f_c)."""
        return 0.5 / self.corner_hz


@dataclass(frozen=True)
class JitterSeries:
    """An image's jitter correction: its spline, knot blocks and stated PSD."""

    spline: AttitudeSpline
    knots: list[ParameterBlock]   # one per knot
    psd: GaussMarkovPSD

    def __post_init__(self) -> None:
        if len(self.knots) != self.spline.n_knots:
            raise ValueError(f"{len(self.knots)} knot blocks for a spline of {self.spline.n_knots} knots")
        if any(b.modes != self.knots[0].modes for b in self.knots) or self.knots[0].weighted_index.size:
            raise ValueError("jitter knots must all estimate the same axes, free (the PSD prior constrains them)")

    @property
    def index(self) -> np.ndarray:
        """Indices (into roll, pitch, yaw) of the estimated axes."""
        return self.knots[0].variable_index


def parallax_pairs(point_ids: Sequence[str] | np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Observation pairs of one image that see the same point at different times (staggered
    CCD overlaps, bands): rows (n, 2) of the observations of each point consecutive in time
    (a point seen at t_0 < t_1 < ... gives (t_0, t_1), (t_1, t_2), ...: their differences
    are what the parallax measures) and the along-track time separation dt = tau_2 - tau_1
    (n,) [s] of each pair, from each observation's own time tau (its band's line time)."""
    tau = np.asarray(tau, dtype=float)
    _, point = np.unique(np.asarray(point_ids, dtype=object).astype(str), return_inverse=True)
    order = np.lexsort((tau, point))
    same = point[order][1:] == point[order][:-1]
    rows = np.stack([order[:-1][same], order[1:][same]], 1).reshape(-1, 2)
    return rows, tau[rows[:, 1]] - tau[rows[:, 0]]


def check_design(series: JitterSeries, tau_pairs: npt.ArrayLike, what: str = "jitter") -> float:
    """Refuse a knot spacing the observations cannot support (module docstring, 1-3).
    `tau_pairs` (n, 2): tau of both observations of each parallax pair. Returns the
    smallest time separation [s]."""
    sp, psd = series.spline, series.psd
    fc = psd.corner_hz
    if sp.spacing > psd.nyquist_spacing() * (1 + 1e-12):
        raise JitterDesignError(f"{what}: knots every {sp.spacing:g} s cannot resolve the jitter band up to "
                                f"{fc:g} Hz; the Nyquist rate needs a spacing of at most {psd.nyquist_spacing():g} s")
    tau_pairs = np.asarray(tau_pairs, dtype=float).reshape(-1, 2)
    sep = np.abs(tau_pairs[:, 1] - tau_pairs[:, 0])
    seen = sep > 0
    if not np.any(seen):
        raise JitterDesignError(f"{what}: no observation pair sees the same point at two times (band-to-band "
                                f"or staggered-CCD tie points); the jitter is not observable")
    dt = float(np.min(sep[seen]))
    if fc >= 0.5 / dt:
        raise JitterDesignError(f"{what}: the jitter band up to {fc:g} Hz is at or above the Nyquist rate "
                                f"1/(2 dt) = {0.5 / dt:.3g} Hz of the smallest along-track time separation "
                                f"dt = {dt:.4g} s of its parallax observations; they cannot tell that jitter "
                                f"from an alias")
    if sp.spacing <= 0.5 * dt:
        raise JitterDesignError(f"{what}: knots every {sp.spacing:g} s resolve up to {0.5 / sp.spacing:.3g} Hz, "
                                f"beyond the frequency 1/dt = {1 / dt:.3g} Hz that parallax at the time separation "
                                f"dt = {dt:.4g} s cannot see (only the prior would fix those knot combinations); "
                                f"use a spacing above dt/2 = {0.5 * dt:.4g} s")
    i, _, _ = sp.support(tau_pairs[seen].reshape(-1))
    count = np.bincount(i, minlength=sp.n_knots - 3)
    d = series.index.size
    thin = np.flatnonzero(count < d)
    if thin.size:
        k = int(thin[0])
        raise JitterDesignError(f"{what}: knot interval {k} (tau {sp.tau_a + k * sp.spacing:.4g} to "
                                f"{sp.tau_a + (k + 1) * sp.spacing:.4g} s) holds {count[k]} observation(s) of "
                                f"parallax pairs, fewer than the {d} attitude unknowns each knot adds ({thin.size} such "
                                f"interval(s)); use a larger knot spacing or more tie points")
    return dt
