"""Calibration runs on the simulated field: the job from a configuration, the run over
seeds with normalised errors against the truth, and the transfer test on an independent
scene (checkpoint accuracy with calibrated against nominal parameters)."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
import numpy.typing as npt

from pbcal.factors.focal_plane import Camera
from pbcal.factors.interior import CCD, CCD_NAMES, INTERIOR, NAMES as IOP_NAMES, ccd_blocks, interior_block
from pbcal.factors.mounting import MOUNTING, NAMES as MOUNTING_NAMES, mounting_block
from pbcal.factors.orbit_attitude import OrbitAttitudePlatform
from pbcal.factors.parameters import FIXED, FREE, WEIGHTED, ParameterBlock, ValueSpec
from pbcal.scenarios.atomic import atomic_write_text
from pbcal.scenarios.files import csv_text
from pbcal.scenarios.calibration_field import (ATTITUDE_SIGMA, MOUNTING_LAB_SIGMA, ORBIT_SIGMA, CalibrationField,
                                               FieldPass, independent_scene, simulate_calibration_field)

from ..adjustment.keys import block_label, labelled, parse_label
from ..builders.calibration import CalibrationJob, CalibrationResult, OAImage, calibrate
from ..builders.orientation import GroundPoints, ImageMeasurements
from ..output.summaries import markdown_table, write_calibration

SHAPE = ("a0", "b0", "py", "theta")
Blocks = tuple[ParameterBlock, list[ParameterBlock], ParameterBlock]      # interior, CCDs, mounting
# values of the camera blocks (camera_blocks: interior, per-CCD rows, mounting; None: nominal)
CameraValues = tuple[ValueSpec | None, Sequence[npt.ArrayLike] | np.ndarray | None, npt.ArrayLike | None]


@dataclass
class CalibrationConfig:
    """Per-parameter modes of a calibration run. Unlisted interior and CCD parameters are
    fixed at their nominal values; the datum CCD keeps a0, b0, py, theta fixed."""

    interior: dict[str, str] = field(default_factory=lambda: {"df": FREE, "K1": FREE})
    ccd: dict[str, str] = field(default_factory=lambda: {"a0": FREE, "b0": FREE, "py": FREE, "theta": FREE,
                                                         "delta": FREE})
    datum_ccd: int = 1
    mounting: dict[str, str] = field(default_factory=lambda: {n: WEIGHTED for n in MOUNTING_NAMES})
    mounting_sigma: tuple[float, ...] = MOUNTING_LAB_SIGMA      # priors of the laboratory values
    interior_sigma: dict[str, float] = field(default_factory=dict)
    ccd_sigma: dict[str, float] = field(default_factory=dict)


def camera_blocks(camera: Camera, config: CalibrationConfig, interior_values: ValueSpec | None = None,
                  ccd_values: Sequence[npt.ArrayLike] | np.ndarray | None = None,
                  mounting_values: npt.ArrayLike | None = None) -> Blocks:
    """Interior, per-CCD and mounting blocks of a configuration (nominal values by default)."""
    interior = interior_block(values=interior_values, modes=config.interior,
                              sigmas=config.interior_sigma or None)
    ccds = []
    for i, b in enumerate(ccd_blocks(camera.layout)):
        modes = {n: m for n, m in config.ccd.items() if not (i == config.datum_ccd and n in SHAPE)}
        b = ParameterBlock(b.names, b.values if ccd_values is None else ccd_values[i],
                           [modes.get(n, FIXED) for n in b.names],
                           [config.ccd_sigma.get(n, np.nan) for n in b.names], b.units)
        ccds.append(b)
    mounting = mounting_block(np.zeros(6) if mounting_values is None else mounting_values,
                              [config.mounting.get(n, FIXED) for n in MOUNTING_NAMES], config.mounting_sigma)
    return interior, ccds, mounting


def image_blocks(p: FieldPass) -> tuple[ParameterBlock, ParameterBlock]:
    """Trajectory and attitude blocks of a pass from its metadata: orbit-data positions
    weighted (ORBIT_SIGMA), velocity terms fixed (Eq. 29); star-tracker angles and rates
    weighted (ATTITUDE_SIGMA), second-order attitude terms fixed at zero."""
    platform = cast(OrbitAttitudePlatform, p.platform)      # a field pass is imaged by an OA-P platform
    tn = platform.trajectory.names
    t_modes = [WEIGHTED] * 9 + [FIXED] * 9
    t_sig = list(ORBIT_SIGMA) * 3 + [np.nan] * 9
    traj = ParameterBlock(tn, p.orbit_data, t_modes, t_sig, platform.trajectory.units)
    an = platform.attitude.names
    a_modes = [WEIGHTED, WEIGHTED, FIXED] * 3
    a_sig = [ATTITUDE_SIGMA[0], ATTITUDE_SIGMA[1], np.nan] * 3
    att = ParameterBlock(an, p.star_tracker, a_modes, a_sig, platform.attitude.units)
    return traj, att


def field_job(fld: CalibrationField, config: CalibrationConfig | None = None, passes: Sequence[FieldPass] | None = None,
              blocks: Blocks | None = None, gcp: Sequence[int] | None = None) -> CalibrationJob:
    """CalibrationJob on the simulated field. `blocks` = (interior, ccds, mounting) to use
    instead of the configuration's (e.g. calibrated values, fixed); `gcp` = indices."""
    config = config or CalibrationConfig()
    passes = fld.passes if passes is None else passes
    images = []
    for p in passes:
        o = p.observations
        pid = [fld.point_ids[i] for i in o["point"]]
        meas = ImageMeasurements(pid, o["ccd"], o["C"], o["L"], np.full(len(pid), fld.sigma_px))
        traj, att = image_blocks(p)
        images.append(OAImage(p.name, "OA-P", traj, att, meas))
    n = len(fld.point_ids)
    ground = GroundPoints(list(fld.point_ids), fld.X_survey, np.full((n, 3), fld.sigma_ground))
    camera = cast(Camera, fld.camera)           # the field's camera (scenarios types it as object)
    interior, ccds, mounting = (blocks if blocks is not None
                                else camera_blocks(camera, config, mounting_values=fld.lab_mounting))
    gcp = fld.gcp if gcp is None else gcp
    used = set(gcp) | set(fld.check)
    for img in images:                     # points that are neither GCP nor checkpoint are dropped
        m = img.measurements
        keep = [k for k, q in enumerate(m.point_ids) if fld.point_ids.index(q) in used]
        img.measurements = m.rows(keep)
    return CalibrationJob(camera, images, ground, [fld.point_ids[i] for i in gcp],
                          [fld.point_ids[i] for i in fld.check], interior, ccds, mounting)


def truth_of(fld: CalibrationField) -> dict[str, float]:
    """{label.name: truth} of the camera blocks."""
    t = labelled(block_label(INTERIOR, None, False), IOP_NAMES, fld.truth_interior)
    for i, row in enumerate(fld.truth_ccds):
        t.update(labelled(block_label(CCD, None, False, i), CCD_NAMES, row))
    t.update(labelled(block_label(MOUNTING, None, False), MOUNTING_NAMES, fld.truth_mounting))
    return t


def run_calibration_seeds(seeds: Iterable[int], config: CalibrationConfig | None = None,
                          progress: Callable[[int, CalibrationResult], object] | None = None) -> list[dict[str, Any]]:
    """Per camera parameter: truth, estimates, sigmas and normalised errors over seeds."""
    rows: dict[str, dict[str, Any]] = {}
    for seed in seeds:
        fld = simulate_calibration_field(seed)
        res = calibrate(field_job(fld, config))
        truth = truth_of(fld)
        sig = res.sigmas()
        est = res.estimates()
        add_seed(rows, truth, est, sig, res.parameter_names)
        if progress:
            progress(seed, res)
    out = []
    for name, r in rows.items():
        st = seed_statistics(r)
        out.append(dict(name=name, block=parse_label(name).block, truth=r["truth"], mean_estimate=st["mean_estimate"],
                        mean_sigma=st["mean_sigma"], mean_normalised_error=st["mean_z"],
                        std_normalised_error=st["std_z"], max_abs_normalised_error=st["max_abs_z"],
                        seeds=st["seeds"]))
    return out


def add_seed(rows: dict[str, dict[str, Any]], truth: Mapping[str, float], est: Mapping[str, tuple[float, str]],
             sig: Mapping[str, float], names: Iterable[str]) -> None:
    """Append one seed's estimate and sigma of every parameter of `names` that has a truth
    to rows[name] = {truth, est: [...], sigma: [...]}."""
    for name in names:
        if name in truth and name in sig:
            r = rows.setdefault(name, dict(truth=truth[name], est=[], sigma=[]))
            r["est"].append(est[name][0])
            r["sigma"].append(sig[name])


def seed_statistics(r: Mapping[str, Any]) -> dict[str, Any]:
    """Over the seeds of one parameter (add_seed's row): mean estimate and sigma, the
    normalised errors z = (estimate - truth) / sigma: mean, sample std (NaN for one seed),
    max |z|, how many beyond 3, and the number of seeds."""
    est, sig = np.array(r["est"]), np.array(r["sigma"])
    z = (est - r["truth"]) / sig
    return dict(mean_estimate=float(est.mean()), mean_sigma=float(sig.mean()), mean_z=float(z.mean()),
                std_z=float(z.std(ddof=1)) if len(z) > 1 else float("nan"), max_abs_z=float(np.max(np.abs(z))),
                beyond_3=int(np.sum(np.abs(z) > 3)), seeds=len(z))


def transfer_test(fld: CalibrationField, calibrated: CameraValues, seed: int = 0,
                  n_gcp: int = 9) -> dict[str, tuple[float, float]]:
    """Orient an independent pass with few GCPs, the camera blocks fixed at the calibrated
    values and at the nominal ones (laboratory mounting, nominal interior); returns
    {label: (rmse_E, rmse_N)} of its checkpoints."""
    scene = independent_scene(fld, seed)
    rng = np.random.default_rng(seed)
    gcp = sorted(rng.choice(fld.gcp, n_gcp, replace=False).tolist())
    fixed = CalibrationConfig(interior={}, ccd={}, mounting={})
    out = {}
    for label, values in (("calibrated", calibrated), ("nominal", (None, None, fld.lab_mounting))):
        blocks = camera_blocks(cast(Camera, fld.camera), fixed, *values)      # the field's camera
        res = calibrate(field_job(fld, fixed, passes=[scene], blocks=blocks, gcp=gcp))
        cp = res.checkpoints[scene.name]
        out[label] = (cp.rmse_e, cp.rmse_n)
    return out


CALIBRATION_COLUMNS = ("name", "block", "truth", "mean_estimate", "mean_sigma", "mean_normalised_error",
                       "std_normalised_error", "max_abs_normalised_error", "seeds")


def write_calibration_experiments(folder: str, rows: Sequence[Mapping[str, Any]], result: CalibrationResult,
                                  truth: Mapping[str, float], transfer: Mapping[str, tuple[float, float]]) -> None:
    """calibration.csv (per parameter over seeds), calibration.md (that table and the
    transfer test) and the first run's calibration_report.json / .md."""
    atomic_write_text(os.path.join(folder, "calibration.csv"), csv_text(rows, CALIBRATION_COLUMNS))
    md = ["# Calibration field over seeds\n",
          "Normalised error z = (estimate - truth) / sigma (unscaled covariance); over many seeds its mean "
          "should be near 0 and its standard deviation near 1.\n",
          markdown_table(rows, CALIBRATION_COLUMNS, {"truth": ".4g", "mean_estimate": ".4g", "mean_sigma": ".3g"}),
          "\n## Transfer to an independent scene (9 GCPs, camera blocks fixed)\n",
          "| camera blocks | checkpoint RMSE X_L (m) | checkpoint RMSE Y_L (m) |", "|---|---|---|"]
    md += [f"| {k} | {e:.3f} | {n:.3f} |" for k, (e, n) in transfer.items()]
    atomic_write_text(os.path.join(folder, "calibration.md"), "\n".join(md) + "\n")
    write_calibration(folder, result, truth)
