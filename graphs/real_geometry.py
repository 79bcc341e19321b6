"""Adjustment of one real image to ground control: the vendor geometry is the reference and
small corrections to it are estimated (``pbcal.factors.ephemeris.CorrectedPlatform``).

    R(tau) = R_vendor(tau + dt) Q(bias + rate (tau - tau_ref)),  X_S = X_vendor(tau + dt)

Variables: the attitude-correction block A(0) (roll, pitch, yaw bias [rad] and rates
[rad/s] about the camera axes; by default weighted, a-priori 0 +- 10 arcsec and
0 +- 1 arcsec/s, star-tracker-level knowledge), the line-time offset block D(0) (dt [s],
default weighted 0 +- 1e-4 s: along track, dt and the pitch bias move the image almost
identically, so one of them needs a prior), and one Point3 per GCP with its survey prior.
One collinearity factor per GCP observation (ImageObservations) with the product's own
interior (look angles or focal plane, fixed); the vendor platform and interior carry no
parameters. Solved with pbcal's LM loop; covariance of the correction blocks from the QR
Bayes tree (joint_covariance); sigma0^2 = v'Pv / r with r = 2 n_obs + prior rows - unknowns,
the chi-square test; checkpoints (not in the graph) intersected at their own ellipsoidal
height with the reference geometry (before) and the adjusted one (after), errors E, N, U
in the local geodetic frame at the GCP centroid.

Measurements are in pbcal's pixel convention (MetadataImage.to_pbcal converts the
product's); residuals are reported in pixels (focal-plane residual / angular pixel size).
"""

from dataclasses import dataclass, field

import gtsam
import numpy as np

from pbcal.factors.collinearity_factor import ImageObservations
from pbcal.factors.ephemeris import ATTITUDE_CORRECTION, ATTITUDE_CORRECTION_NAMES, TIME_OFFSET, CorrectedPlatform
from pbcal.factors.frames import EcefFrame, TopocentricFrame
from pbcal.factors.interior import CCD
from pbcal.factors.parameters import FIXED, WEIGHTED, ParameterBlock
from pbcal.factors.sensor_model import ImageModel

from .assembly import Solution, Variables
from .solve import solve
from .keys import attitude_key, point_key, time_offset_key
from .optimizer import key_dimensions
from .orientation import (check_points, add_gcp_priors, check_gcps_in_scene, evaluate_checkpoints,
                          validate_measurements)
from .statistics import AdjustmentSummary, chi_square_test, rmse

ARCSEC = np.pi / 180.0 / 3600.0
_DISPLAY = {"rad": (1 / ARCSEC, "arcsec"), "rad/s": (1 / ARCSEC, "arcsec/s"), "s": (1e6, "us")}
ATTITUDE_CORRECTION_KEY = attitude_key(0)


def correction_blocks(sigma_bias=10 * ARCSEC, sigma_rate=1 * ARCSEC, sigma_dt=1e-4, values=None):
    """(attitude correction, time offset) ParameterBlocks, weighted with prior mean 0 (or
    `values`: 7 numbers, the six attitude corrections then dt) and the given sigmas
    [rad, rad/s, s]; a sigma of None makes those parameters free, 0 fixes them."""
    v = np.zeros(7) if values is None else np.asarray(values, dtype=float).reshape(-1)
    if v.shape != (7,):
        raise ValueError(f"correction values: need 7 numbers ({', '.join(ATTITUDE_CORRECTION_NAMES)}, dt), "
                         f"got {v.size}")

    def mode(s):
        return "free" if s is None else FIXED if s == 0 else WEIGHTED

    sig = [sigma_bias] * 3 + [sigma_rate] * 3 + [sigma_dt]
    modes = [mode(s) for s in sig]
    sig = [np.nan if s is None else s for s in sig]
    att = ParameterBlock(ATTITUDE_CORRECTION_NAMES, v[:6], modes[:6], sig[:6], ("rad",) * 3 + ("rad/s",) * 3)
    dt = ParameterBlock(("dt",), v[6:], modes[6:], sig[6:], ("s",))
    return att, dt


@dataclass
class RealImageJob:
    """image: a MetadataImage (reader output); measurements: orientation.ImageMeasurements
    (pbcal pixels); ground: orientation.GroundPoints (ECEF, sigmas E, N, U); attitude /
    time_offset: correction blocks (default ``correction_blocks()``); tau_ref: epoch of the
    attitude biases [s from the first line] (default: the scene's centre line)."""

    image: object
    measurements: object
    ground: object
    gcp_ids: list
    check_ids: list = field(default_factory=list)
    attitude: ParameterBlock = None
    time_offset: ParameterBlock = None
    tau_ref: float = None


@dataclass
class RealGeometryResult(AdjustmentSummary):
    blocks: dict                     # label -> estimated ParameterBlock
    parameter_names: list            # of the estimated correction parameters
    covariance: np.ndarray           # unscaled (a-priori sigma0 = 1), same order
    n_obs: int
    n_gcp: int
    redundancy: int
    chi2: object                     # statistics.ChiSquareTest
    residuals_px: np.ndarray         # (n_obs, 2) predicted - measured [px]
    rmse_px: tuple                   # (along x_c, across y_c) [px]
    condition: float
    iterations: list
    checkpoints_before: object = None   # orientation.Checkpoints with the reference geometry
    checkpoints: object = None          # ... and with the adjusted one
    solution: object = None

    def estimates(self):
        """{label.name: (value, mode)} of every correction parameter, fixed ones included."""
        return {f"{label}.{n}": (float(v), m) for label, b in self.blocks.items()
                for n, v, m in zip(b.names, b.values, b.modes)}

    def summary(self):
        """Text report: estimates with unscaled and sigma0-scaled sigmas (arcsec, arcsec/s,
        microseconds), sigma0^2 and the chi-square test, residual and checkpoint RMSE."""
        est = self.estimates()
        lines = []
        for name, s, ss in zip(self.parameter_names, self.sigmas().values(), self.sigmas(scaled=True).values()):
            label, par = name.split(".", 1)
            unit = self.blocks[label].units[self.blocks[label].names.index(par)]
            f, u = _DISPLAY[unit]
            lines.append(f"{name:32s} {est[name][0] * f:+10.4f} +- {s * f:.4f} (scaled {ss * f:.4f}) {u}")
        c = self.chi2
        lines.append(f"sigma0^2 {c.sigma0_sq:.4f}: v'Pv {c.vtpv:.2f}, r = {c.redundancy}, chi-square "
                     f"[{c.lower:.1f}, {c.upper:.1f}] {'passed' if c.passed else 'FAILED'}")
        lines.append(f"{self.n_obs} observations of {self.n_gcp} GCPs: residual RMSE {self.rmse_px[0]:.3f} px "
                     f"(along), {self.rmse_px[1]:.3f} px (across)")
        for what, ck in (("before", self.checkpoints_before), ("after", self.checkpoints)):
            if ck is not None:
                lines.append(f"checkpoints {what} ({len(ck.ids)}): RMSE E {ck.rmse_e:.3f} m, N {ck.rmse_n:.3f} m")
        return "\n".join(lines)


def _fixed_blocks(state):
    """The product's own (parameter-free) state as fixed blocks for ImageObservations."""
    out = {}
    for role, v in state.items():
        if role == CCD:
            out[CCD] = [(ParameterBlock([f"{role}{i}.{k}" for k in range(len(r))], r, [FIXED] * len(r)), None)
                        for i, r in enumerate(np.atleast_2d(v))]
        else:
            v = np.asarray(v, dtype=float).reshape(-1)
            out[role] = (ParameterBlock([f"{role}.{k}" for k in range(v.size)], v, [FIXED] * v.size), None)
    return out


def _check_blocks(att, dt):
    for block, names in ((att, ATTITUDE_CORRECTION_NAMES), (dt, ("dt",))):
        if tuple(block.names) != names:
            raise ValueError(f"correction block {block.names} does not match the corrected platform's {names}")


def corrected_model(image, tau_ref=None):
    """ImageModel of `image` (MetadataImage) whose platform is the vendor's with correction
    blocks; tau_ref default: the scene's centre line."""
    camera = image.model.camera
    if tau_ref is None:
        tau_ref = 0.5 * (camera.n_lines - 1) * camera.line_period
    platform = CorrectedPlatform(image.model.platform, tau_ref)
    return ImageModel(camera, platform, frame=image.model.frame, interior=image.model.interior)


def adjust_real_image(job, lm=None, progress=None):
    """Solve and judge the adjustment of `job` (RealImageJob); see the module docstring."""
    default_att, default_dt = correction_blocks()
    att = job.attitude if job.attitude is not None else default_att
    dtb = job.time_offset if job.time_offset is not None else default_dt
    _check_blocks(att, dtb)
    image, m = job.image, job.measurements
    model = corrected_model(image, job.tau_ref)
    camera = model.camera
    validate_measurements(camera, m)
    gcp_idx, chk_idx, obs_of = check_points(job)
    fixed = _fixed_blocks(image.state)
    state0 = {**image.state, ATTITUDE_CORRECTION: att.values, TIME_OFFSET: dtb.values}
    X_gcp = np.asarray(job.ground.X, dtype=float)[gcp_idx]
    check_gcps_in_scene(model, state0, X_gcp, job.gcp_ids)
    local = TopocentricFrame(np.mean(X_gcp, axis=0))

    var = Variables()
    k_att = var.add("attitude_correction", att, ATTITUDE_CORRECTION_KEY)
    k_dt = var.add("time_offset", dtb, time_offset_key(0))
    if not var.keys:
        raise ValueError("every correction parameter is fixed: nothing to adjust")
    rows = np.array([r for p in job.gcp_ids for r in obs_of[p]], dtype=int)
    gcp_key = {p: point_key(i) for i, p in enumerate(job.gcp_ids)}
    batch = ImageObservations(
        model, {**fixed, ATTITUDE_CORRECTION: (att, k_att), TIME_OFFSET: (dtb, k_dt)},
        np.asarray(m.ccd)[rows], np.asarray(m.C)[rows], np.asarray(m.L)[rows],
        [gcp_key[m.point_ids[r]] for r in rows], np.asarray(m.sigma_px, dtype=float)[rows] * camera.pixel_size)
    graph = gtsam.NonlinearFactorGraph()
    for f in batch.factors():
        graph.add(f)
    values = gtsam.Values()
    n_prior = add_gcp_priors(graph, values, job.ground, job.gcp_ids, gcp_idx, gcp_key, EcefFrame(), local)
    n_prior += var.insert(graph, values)
    redundancy = 2 * rows.size + n_prior - sum(key_dimensions(values).values())
    if redundancy <= 0:
        raise ValueError(f"redundancy {redundancy}: {rows.size} GCP observations cannot determine "
                         f"{sum(b.n_variables for b in var.blocks.values())} corrections; add GCPs or priors")
    sv = solve(graph, values, var, list(gcp_key.values()), f"real-geometry adjustment of {image.path}",
               lm=lm, progress=progress)
    res, cov = sv.result, sv.covariance

    solved = var.estimated(res.values)
    att_s, dt_s = solved.get(k_att, att), solved.get(k_dt, dtb)
    r_px = batch.evaluate(res.values)[0] / camera.pixel_size
    result = RealGeometryResult(
        {"attitude_correction": att_s, "time_offset": dt_s}, sv.parameter_names, cov,
        int(rows.size), len(job.gcp_ids), redundancy, chi_square_test(2.0 * res.error, redundancy), r_px,
        (float(rmse(r_px[:, 0])), float(rmse(r_px[:, 1]))), sv.condition, res.iterations,
        solution=Solution(graph, res.values, res.linear, sv.ordering, var, gcp_key, [(image.path, batch, rows)]))
    if job.check_ids:
        state1 = {**image.state, ATTITUDE_CORRECTION: att_s.values, TIME_OFFSET: dt_s.values}
        zero = {**image.state, ATTITUDE_CORRECTION: np.zeros(6), TIME_OFFSET: np.zeros(1)}
        result.checkpoints_before = evaluate_checkpoints(model, zero, m, job.ground, job.check_ids, chk_idx,
                                                         obs_of, local)
        result.checkpoints = evaluate_checkpoints(model, state1, m, job.ground, job.check_ids, chk_idx, obs_of,
                                                  local)
    return result
