"""Covariance products of a solved job, and first-order propagation to derived quantities.

Parameters (``covariance_products``): the joint covariance of the non-point parameters
(QR Bayes tree, graphs.adjustment.covariance), per block (label before the first '.') and joint,
correlation matrices with the parameter names; every product says whether it is UNSCALED
(a-priori sigma0 = 1) or SCALED by the a-posteriori sigma0^2 = v'Pv / r.

Ground points of the graph (``point_covariance``): the joint marginal of the point's
Point3 key, rotated into the local geodetic frame (E, N, U) AT THE POINT:
Sigma_ENU = R_l' R_f Sigma R_f' R_l (R_f: model frame -> ECEF, R_l: ENU -> ECEF).
Error ellipse (2-D, E-N block) and ellipsoid (3-D): semi-axes k sqrt(lambda_i) of the
eigenvalues, k = sqrt(chi2(dof; p)) for confidence p (k = 1: standard ellipse); azimuth of
the major axis from North, clockwise.

Pixel -> ground at a height (``Propagator.ground_of_pixel``), first-order and ANALYTIC via
the collinearity Jacobians (implicit function theorem). The ground point G of pixel
(C, L) at height h0 solves F(theta, G) = [r(theta, G; C, L); h(G) - h0] = 0 with r the
collinearity residual (sensor_model.residuals). Hence
    dG = -[dr/dG; dh/dG]^-1 [dr/dtheta dtheta + dr/d(C,L) d(C,L)]
with dh/dG = n' R_f (ellipsoid normal n; for a local plane Z = z0: e_z'), and
    Sigma_G = K_theta Sigma_theta K_theta' + K_px Sigma_px K_px'
(the pixel term only when a pixel sigma is given; Sigma_px: ``Propagator.pixel_covariance``,
the collinearity factor's noise, isotropic in the focal plane). ``method="numeric"`` uses central
differences of the model's image_to_ground instead (step 1e-3 sigma per parameter), as a
cross-check.

Ground -> image (``Propagator.image_of_ground``): (C, L) of X solves r(theta, X; C, L) = 0,
so d(C,L) = -[dr/d(C,L)]^-1 (dr/dtheta dtheta + dr/dX dX) and
    Sigma_CL = K_theta Sigma_theta K_theta' + K_X Sigma_X K_X'   [px^2].
dr/d(C,L) = [-d(x_c,y_c)/dC, d(predicted)/dL] (the same derivatives as ground-to-image).

Checkpoints at a solution (``single_image_checkpoint_covariances``, used by the result folder
at the solution and by ``pbcal analyze`` at the initial state): ground_of_pixel at each
checkpoint's surveyed height with its pixel sigma. Multi-image checkpoints
(``multi_image_checkpoint_covariances``): the first-order covariance of the least-squares
intersection of a point's rays, each ray's collinearity residual whitened by its pixel
noise (A = N^-1/2 dr), U = sum A_X'A_X, W = sum A_X'A_theta,
    C = U^-1 + U^-1 W Sigma_theta W' U^-1
(``intersection_covariance``; the Schur point covariance of graphs.adjustment.schur).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import cast

import gtsam
import numpy as np
import numpy.typing as npt
from scipy import stats

from pbcal.factors.frames import EcefFrame, TopocentricFrame, ecef_to_geodetic, ellipsoid_normal, enu_axes
from pbcal.factors.interior import CCD
from pbcal.factors.jitter import JITTER, AttitudeSpline, JitteredPlatform
from pbcal.factors.platform_models import ECEF
from pbcal.factors.sensor_model import POINT

from ..adjustment.checkpoints import MultiImageCheckpoints
from ..adjustment.ground import reference_band_rows, rows_by_point
from ..adjustment.problem import Adjustment
from ..adjustment.result import AdjustmentResult
from ..adjustment.variables import Solution
from ..adjustment.keys import ParameterId


UNSCALED = "unscaled (a-priori sigma0 = 1)"


def scaled_label(sigma0_sq: float) -> str:
    return f"scaled by the a-posteriori sigma0^2 = {sigma0_sq:.4g}"


@dataclass
class Covariance:
    """A labelled covariance: names, matrix, and whether it is scaled."""

    names: list[str]
    matrix: np.ndarray
    label: str

    @property
    def sigmas(self) -> dict[str, float]:
        return dict(zip(self.names, np.sqrt(np.diag(self.matrix))))

    @property
    def correlation(self) -> np.ndarray:
        s = np.sqrt(np.diag(self.matrix))
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.matrix / np.outer(s, s)

    def strong_correlations(self, threshold: float = 0.9) -> list[tuple[str, str, float]]:
        """[(name_i, name_j, rho)] with |rho| > threshold, strongest first."""
        c = self.correlation
        out = [(self.names[i], self.names[j], float(c[i, j])) for i in range(len(c))
               for j in range(i + 1, len(c)) if abs(c[i, j]) > threshold]
        return sorted(out, key=lambda t: -abs(t[2]))

    def select(self, names: Sequence[str]) -> Covariance:
        idx = [self.names.index(n) for n in names]
        return Covariance(list(names), self.matrix[np.ix_(idx, idx)], self.label)


@dataclass
class CovarianceProducts:
    """Joint and per-block covariances of a result's non-point parameters."""

    ids: list[ParameterId]       # the parameters, in covariance order
    unscaled: np.ndarray
    sigma0_sq: float

    @property
    def names(self) -> list[str]:
        return [p.label for p in self.ids]

    def joint(self, scaled: bool = False) -> Covariance:
        return Covariance(self.names, self.unscaled * (self.sigma0_sq if scaled else 1.0),
                          scaled_label(self.sigma0_sq) if scaled else UNSCALED)

    @property
    def blocks(self) -> list[str]:
        """Labels of the blocks, in covariance order."""
        return list(dict.fromkeys(p.block.label for p in self.ids))

    def block(self, label: str, scaled: bool = False) -> Covariance:
        names = [p.label for p in self.ids if p.block.label == label]
        if not names:
            raise ValueError(f"no block {label!r}; blocks: {', '.join(self.blocks)}")
        return self.joint(scaled).select(names)


def covariance_products(result: AdjustmentResult) -> CovarianceProducts:
    """CovarianceProducts of an OrientationResult or CalibrationResult."""
    return CovarianceProducts(list(result.parameter_ids), np.asarray(result.covariance), float(result.sigma0_sq))


def enu_rotations(frame: EcefFrame | TopocentricFrame, at_ecef: npt.ArrayLike) -> np.ndarray:
    """R (N, 3, 3) taking model-frame vectors to the geodetic E, N, U at each point of
    `at_ecef` (N, 3) (factors.frames.enu_axes), in one batch."""
    return np.swapaxes(enu_axes(np.atleast_2d(np.asarray(at_ecef, float))), 1, 2) @ frame.rotation


@dataclass
class Ellipse:
    """Standard (k = 1) or confidence error ellipse / ellipsoid."""

    semi_axes: np.ndarray           # (2,) or (3,) [m], largest first
    axes: np.ndarray                # columns: unit vectors (E, N[, U])
    azimuth_deg: float              # of the major axis, from North clockwise
    confidence: float
    k: float


def error_ellipse(cov: npt.ArrayLike, confidence: float | None = None) -> Ellipse:
    """Ellipse (2x2 E-N covariance) or ellipsoid (3x3 E-N-U); confidence None: k = 1."""
    cov = np.asarray(cov, dtype=float)
    dof = cov.shape[0]
    if cov.shape not in ((2, 2), (3, 3)):
        raise ValueError(f"error ellipse of a {cov.shape} covariance: need 2x2 (E, N) or 3x3 (E, N, U)")
    k = 1.0 if confidence is None else float(np.sqrt(stats.chi2.ppf(confidence, dof)))
    lam, V = np.linalg.eigh(0.5 * (cov + cov.T))
    lam, V = lam[::-1], V[:, ::-1]
    az = float(np.degrees(np.arctan2(V[0, 0], V[1, 0])) % 180.0)
    return Ellipse(k * np.sqrt(np.maximum(lam, 0.0)), V, az,
                   float(stats.chi2.cdf(1.0, dof)) if confidence is None else confidence, k)


def point_covariance(result: AdjustmentResult, point_id: str,
                     scaled: bool = False) -> tuple[np.ndarray, np.ndarray, str]:
    """(ECEF position, Sigma_ENU (3, 3) at the point, label) of a ground point of the graph
    (GCP or tie point), from the joint marginal of its Point3 key."""
    X, S, label = point_covariances_enu(result, [point_id], scaled)
    return X[0], S[0], label


def point_covariances_enu(result: AdjustmentResult, point_ids: Sequence[str],
                          scaled: bool = False) -> tuple[np.ndarray, np.ndarray, str]:
    """(ECEF positions (N, 3), Sigma_ENU (N, 3, 3) each at its point, label) of ground points
    of the graph (GCPs, tie points), from the structured solver's point marginals
    (schur.SchurSystem or optimizer.GraphSystem point_covariances) rotated into the local
    geodetic axes at each point (module docstring); unscaled unless `scaled`."""
    sol = cast(Solution, result.solution)      # a solver's result carries its solution
    missing = [p for p in point_ids if p not in sol.point_keys]
    if missing:
        raise ValueError(f"point {missing[0]!r} is not a variable of the graph (checkpoints are not)")
    if not point_ids:
        return np.zeros((0, 3)), np.zeros((0, 3, 3)), scaled_label(result.sigma0_sq) if scaled else UNSCALED
    keys = [sol.point_keys[p] for p in point_ids]
    S = sol.system.point_covariances(keys, sol.variables.keys)
    frame = _frame(sol)
    X = frame.to_ecef(np.array([sol.values.atPoint3(k) for k in keys]).reshape(-1, 3))
    R = enu_rotations(frame, X)                                  # model frame -> E, N, U at each point
    f = result.sigma0_sq if scaled else 1.0
    return X, f * R @ S @ np.swapaxes(R, 1, 2), scaled_label(result.sigma0_sq) if scaled else UNSCALED


def _frame(sol: Solution) -> EcefFrame | TopocentricFrame:
    return sol.batches[0][1].model.frame


@dataclass
class GroundUncertainty:
    """Points (N, 3) ECEF, Sigma_ENU (N, 3, 3) at each point, standard ellipses (E, N),
    label (scaled or not) and method."""

    points: np.ndarray
    cov_enu: np.ndarray
    ellipses: list[Ellipse]
    label: str
    method: str


@dataclass
class ImageUncertainty:
    ccd: np.ndarray
    C: np.ndarray
    L: np.ndarray
    cov_px: np.ndarray              # (N, 2, 2) of (C, L) [px^2]
    label: str


class Propagator:
    """First-order propagation through one image's model of a solved job.

    solution: variables.Solution; image: batch name (calibration: the image name;
    orientation: the model name; default the first); sigma0_sq: scale factor of the
    parameter covariance (None: unscaled)."""

    def __init__(self, solution: Solution, image: str | None = None, sigma0_sq: float | None = None) -> None:
        names = [n for n, _, _ in solution.batches]
        if image is None:
            image = names[0]
        if image not in names:
            raise ValueError(f"no image {image!r}; images: {', '.join(map(str, names))}")
        self.batch = next(b for n, b, _ in solution.batches if n == image)
        self.model = self.batch.model
        self.keys = [int(k) for k in solution.variables.keys]
        self.names = [n for k in self.keys for n in solution.variables.names(k)]
        dims = [solution.variables.blocks[k].n_variables for k in self.keys]
        self.offset = dict(zip(self.keys, np.cumsum([0] + dims[:-1])))
        self.n = int(sum(dims))
        self.cov = solution.system.covariance(self.keys)
        self.scale = 1.0 if sigma0_sq is None else float(sigma0_sq)
        self.label = UNSCALED if sigma0_sq is None else scaled_label(sigma0_sq)
        self.state = self.batch.state(solution.values)
        self.values = solution.values

    # Jacobians ----------------------------------------------------------------------

    def _theta_jacobian(self, J: Mapping[str, np.ndarray], ccd: np.ndarray, L: np.ndarray) -> np.ndarray:
        """d r / d theta (N, 2, n) in parameter_names order from model.residuals' blocks:
        the image's blocks, its CCD's block and, on a jittered image, the 4 knots of each
        pixel's support (J[JITTER] columns 3 s + axis, factors.jitter.JitteredPlatform)."""
        N = len(ccd)
        out = np.zeros((N, 2, self.n))
        if JITTER in J and self.batch.knot_blocks:
            series = cast(AttitudeSpline, cast(JitteredPlatform, self.model.platform).series)   # knots: a spline
            first = series.support(self.model.tau(L))[0]
            axes = self.batch.knot_index
            start = np.array([self.offset[int(k)] for _, k in self.batch.knot_blocks])
            rows = np.arange(N)[:, None, None]
            for s in range(4):
                out[rows, np.arange(2)[None, :, None], (start[first + s][:, None] + np.arange(axes.size))[:, None, :]] \
                    += J[JITTER][:, :, 3 * s + axes]
        for role, (block, key) in self.batch.blocks.items():
            if key is None or role not in J:
                continue
            o = self.offset[key]
            out[:, :, o:o + block.n_variables] += J[role][:, :, block.variable_index]
        if CCD in J:
            for i, (block, key) in enumerate(self.batch.family_blocks.get(CCD, [])):
                if key is None:
                    continue
                sel = np.asarray(ccd) == i
                o = self.offset[key]
                out[sel, :, o:o + block.n_variables] += J[CCD][sel][:, :, block.variable_index]
        return out

    def _pixel_jacobian(self, ccd: npt.ArrayLike, C: npt.ArrayLike, L: npt.ArrayLike, X: np.ndarray) -> np.ndarray:
        """d r / d(C, L) (N, 2, 2)."""
        dC = -self.model.interior.column_derivative(self.state, ccd, C)
        dL = self.model.predicted_line_rate(self.state, L, X)
        return np.stack([dC, dL], -1)

    def pixel_covariance(self, ccd: npt.ArrayLike, C: npt.ArrayLike, L: npt.ArrayLike, X: np.ndarray,
                         sigma_px: float) -> np.ndarray:
        """(N, 2, 2) covariance [px^2] of (C, L) of a measurement of pixel sigma `sigma_px`: the
        collinearity factor's noise, isotropic in the focal plane with sigma = sigma_px x pixel
        size (factors.collinearity_factor.ImageObservations), through d(C, L) = Jp^-1 dr:
        (sigma_px pixel size)^2 (Jp' Jp)^-1, Jp = dr/d(C, L) at the model-frame points X.
        Columns get sigma_px; lines sigma_px x pixel size / |focal-plane motion per line|."""
        Jp = self._pixel_jacobian(ccd, C, L, X)
        return (sigma_px * self.model.camera.pixel_size) ** 2 * np.linalg.inv(np.swapaxes(Jp, 1, 2) @ Jp)

    def ray_jacobians(self, X_ecef: npt.ArrayLike, ccd: npt.ArrayLike, C: npt.ArrayLike,
                      L: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(dr/dX (N, 2, 3) with X in E, N, U at each point [per m], dr/dtheta (N, 2, n)) of
        the collinearity residuals r of pixels (ccd, C, L) at the ground points X_ecef (N, 3)."""
        X_ecef = np.atleast_2d(np.asarray(X_ecef, float))
        ccd = np.atleast_1d(np.asarray(ccd))
        C, L = np.atleast_1d(np.asarray(C, float)), np.atleast_1d(np.asarray(L, float))
        Xm = self.model.frame.from_ecef(X_ecef)
        _, J = self.model.residuals(self.state, ccd, C, L, Xm)
        R = enu_rotations(self.model.frame, X_ecef)                              # model -> E, N, U
        return J[POINT] @ np.swapaxes(R, 1, 2), self._theta_jacobian(J, ccd, L)

    # pixel -> ground ------------------------------------------------------------------

    def ground_of_pixel(self, C: npt.ArrayLike, L: npt.ArrayLike, height: npt.ArrayLike | None = None,
                        plane_z: npt.ArrayLike | None = None, ccd: npt.ArrayLike | None = None,
                        sigma_px: float | None = None, method: str = "analytic") -> GroundUncertainty:
        """GroundUncertainty of pixels (C, L) intersected at `height` (ellipsoidal) or
        `plane_z` (local-frame models). sigma_px: add the measurement's own noise
        (pixel_covariance: the collinearity factor's noise model)."""
        C, L = np.atleast_1d(np.asarray(C, float)), np.atleast_1d(np.asarray(L, float))
        ccd = self.model.camera.layout.ccd_of_column(C) if ccd is None else np.atleast_1d(ccd)
        m, st = self.model, self.state
        G = m.image_to_ground(st, ccd, C, L, height=height, plane_z=plane_z)        # model frame
        if method == "analytic":
            _, J = m.residuals(st, ccd, C, L, G)
            Jt = self._theta_jacobian(J, ccd, L)
            if plane_z is not None:
                dh = np.tile([0.0, 0.0, 1.0], (len(C), 1))
            else:
                lon, lat, _ = ecef_to_geodetic(m.frame.to_ecef(G))
                dh = ellipsoid_normal(lon, lat) @ m.frame.rotation
            Ainv = np.linalg.inv(np.concatenate([J[POINT], dh[:, None, :]], axis=1))     # (N, 3, 3)
            K = -Ainv[:, :, :2] @ Jt                                                    # (N, 3, n)
            Kp = -Ainv[:, :, :2] @ self._pixel_jacobian(ccd, C, L, G)
        elif method == "numeric":
            K = self._numeric(lambda s: m.image_to_ground(s, ccd, C, L, height=height, plane_z=plane_z))
            h = 1e-3
            Kp = np.stack([(m.image_to_ground(st, ccd, C + dc, L + dl, height=height, plane_z=plane_z)
                            - m.image_to_ground(st, ccd, C - dc, L - dl, height=height, plane_z=plane_z)) / (2 * h)
                           for dc, dl in ((h, 0.0), (0.0, h))], -1)
        else:
            raise ValueError(f"method must be 'analytic' or 'numeric', got {method!r}")
        cov = K @ (self.scale * self.cov) @ np.swapaxes(K, 1, 2)
        if sigma_px is not None:
            cov = cov + Kp @ self.pixel_covariance(ccd, C, L, G, float(sigma_px)) @ np.swapaxes(Kp, 1, 2)
        Xe = m.frame.to_ecef(G)
        R = enu_rotations(m.frame, Xe)
        cov_enu = R @ cov @ np.swapaxes(R, 1, 2)
        return GroundUncertainty(Xe, cov_enu, [error_ellipse(c[:2, :2]) for c in cov_enu],
                                 self.label + ("" if sigma_px is None else f", with {sigma_px} px pixel noise"),
                                 "analytic (collinearity Jacobians)" if method == "analytic"
                                 else "central differences of image_to_ground")

    def _numeric(self, fun: Callable[[dict[str, np.ndarray]], np.ndarray]) -> np.ndarray:
        """d fun(state) / d theta by central differences, step 1e-3 sigma per parameter."""
        sig = np.sqrt(np.maximum(np.diag(self.cov), 1e-30))
        cols = []
        for j in range(self.n):
            h = 1e-3 * sig[j]
            cols.append((fun(self._perturbed(j, h)) - fun(self._perturbed(j, -h))) / (2 * h))
        return np.stack(cols, -1)

    def _perturbed(self, j: int, h: float) -> dict[str, np.ndarray]:
        key = next(k for k in reversed(self.keys) if self.offset[k] <= j)
        v = gtsam.Values(self.values)
        vec = v.atVector(key).copy()
        vec[j - self.offset[key]] += h
        v.update(key, vec)
        return self.batch.state(v)

    # ground -> image ------------------------------------------------------------------

    def image_of_ground(self, X_ecef: npt.ArrayLike, cov_enu: npt.ArrayLike | None = None) -> ImageUncertainty:
        """ImageUncertainty of ground points X (N, 3) ECEF; cov_enu (N, 3, 3) or (3, 3):
        their own covariance in E, N, U at each point (None: error-free points)."""
        X_ecef = np.atleast_2d(np.asarray(X_ecef, float))
        m, st = self.model, self.state
        Xm = m.frame.from_ecef(X_ecef)
        ccd, C, L = m.ground_to_image(st, Xm)
        _, J = m.residuals(st, ccd, C, L, Xm)
        Binv = np.linalg.inv(self._pixel_jacobian(ccd, C, L, Xm))
        K = -Binv @ self._theta_jacobian(J, ccd, L)
        cov = K @ (self.scale * self.cov) @ np.swapaxes(K, 1, 2)
        if cov_enu is not None:
            R = enu_rotations(m.frame, X_ecef)                           # model -> ENU
            S = np.broadcast_to(np.asarray(cov_enu, float), (len(C), 3, 3))
            S_m = np.swapaxes(R, 1, 2) @ S @ R
            KX = -Binv @ J[POINT]
            cov = cov + KX @ S_m @ np.swapaxes(KX, 1, 2)
        return ImageUncertainty(ccd, C, L, cov, self.label)


# checkpoints at the solution -------------------------------------------------------------

def single_image_checkpoint_covariances(solution: Solution, adj: Adjustment,
                                        sigma0_sq: float | None = None) -> dict[str, tuple[list[str], np.ndarray]]:
    """{image: (checkpoint ids, Sigma_ENU (k, 3, 3) [m^2])} of every checkpoint measurement
    of the image's reference band intersected at the point's surveyed height (ECEF models:
    ellipsoidal; local-frame models: local Z), in the order of
    adjustment.checkpoints.evaluate_checkpoints: Propagator.ground_of_pixel with the
    parameters' covariance of `solution` (unscaled unless sigma0_sq) and the measurement's
    own pixel sigma. U is fixed by the height (its sigma ~ 0): E and N carry the information."""
    out: dict[str, tuple[list[str], np.ndarray]] = {}
    gpos = {p: i for i, p in enumerate(adj.ground.ids)}
    names = {n for n, _, _ in solution.batches}
    for img in adj.images:
        m = reference_band_rows(img.measurements)
        obs = rows_by_point(m)
        pairs = [(p, r) for p in adj.check_ids for r in obs.get(p, [])]
        if not pairs or img.name not in names:
            continue
        pr = Propagator(solution, img.name, sigma0_sq)
        rows = np.array([r for _, r in pairs], dtype=int)
        X = adj.ground.X[[gpos[p] for p, _ in pairs]]
        ccd, C, Ls, sig = (np.asarray(a)[rows] for a in (m.ccd, m.C, m.L, m.sigma_px))
        ecef = pr.model.platform.frame == ECEF
        at = ecef_to_geodetic(X)[2] if ecef else pr.model.frame.from_ecef(X)[:, 2]   # height or local Z
        cov = np.zeros((len(pairs), 3, 3))
        for s0 in np.unique(sig):                  # ground_of_pixel takes one pixel sigma
            k = np.flatnonzero(sig == s0)
            cov[k] = pr.ground_of_pixel(C[k], Ls[k], height=at[k] if ecef else None, plane_z=None if ecef else at[k],
                                        ccd=ccd[k], sigma_px=float(s0)).cov_enu
        out[img.name] = ([p for p, _ in pairs], cov)
    return out


def intersection_covariance(A_X: np.ndarray, A_theta: np.ndarray, cov_theta: np.ndarray) -> np.ndarray:
    """(3, 3) first-order covariance of the least-squares intersection of one point's rays
    from their whitened collinearity Jacobians A_X (k, 2, 3) (point, E, N, U) and A_theta
    (k, 2, n) (parameters of covariance cov_theta): with U = sum A_X'A_X and W = sum
    A_X'A_theta, C = U^-1 + U^-1 W cov_theta W' U^-1, the pixel noise giving U^-1 and the
    parameters the second term: the formula of the ground-point covariance of the Schur
    complement (graphs.adjustment.schur, C_pp), with cov_theta for S^-1."""
    U = np.einsum("kij,kil->jl", A_X, A_X)
    W = np.einsum("kij,kil->jl", A_X, A_theta)
    Uinv = np.linalg.inv(U)
    return Uinv + Uinv @ W @ cov_theta @ W.T @ Uinv


def multi_image_checkpoint_covariances(solution: Solution, adj: Adjustment,
                                       multi: MultiImageCheckpoints) -> np.ndarray:
    """(n, 3, 3) Sigma_ENU [m^2] (unscaled, a-priori sigma0 = 1) of the multi-image checkpoints
    `multi` at their intersected position: intersection_covariance of the rays of their
    reference-band measurements, each ray's residual whitened as the collinearity factor
    whitens it (divided by sigma_px x pixel size: isotropic in the focal plane), with the
    parameters' covariance of `solution`."""
    gpos = {p: i for i, p in enumerate(adj.ground.ids)}
    ref = adj.ground.X[[gpos[p] for p in multi.ids]]
    X = ref + np.einsum("nij,nj->ni", enu_axes(ref), multi.error_enu)     # the intersected points, ECEF
    at = {p: i for i, p in enumerate(multi.ids)}
    names = {n for n, _, _ in solution.batches}
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {p: [] for p in multi.ids}
    cov_theta = np.zeros((0, 0))
    for img in adj.images:
        m = reference_band_rows(img.measurements)
        rows = np.array([r for r, p in enumerate(m.point_ids) if p in at], dtype=int)
        if not rows.size or img.name not in names:
            continue
        pr = Propagator(solution, img.name)
        cov_theta = pr.cov
        idx = [at[m.point_ids[r]] for r in rows]
        ccd, C, L, sig = (np.asarray(a)[rows] for a in (m.ccd, m.C, m.L, m.sigma_px))
        A_X, A_t = pr.ray_jacobians(X[idx], ccd, C, L)
        w = 1.0 / (np.asarray(sig, dtype=float) * pr.model.camera.pixel_size)      # focal-plane sigma^-1
        for k, i in enumerate(idx):
            parts[multi.ids[i]].append((w[k] * A_X[k], w[k] * A_t[k]))
    return np.array([intersection_covariance(np.array([a for a, _ in parts[p]]), np.array([t for _, t in parts[p]]),
                                             cov_theta) for p in multi.ids]).reshape(-1, 3, 3)
