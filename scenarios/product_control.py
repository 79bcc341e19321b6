"""Simulated control for a real vendor product: the product's own geometry with known
corrections injected is the truth, and GCPs and checkpoints are taken from it.

Truth sensor model: the product's platform with an attitude bias and drift and a line-time
offset (factors.ephemeris.CorrectedPlatform, epoch of the biases at the centre line) and the
product's interior with an across-track focal-plane scale (factors.interior_correction):

    R = R_vendor(tau + dt) Q(bias + drift (tau - tau_ref)),   y_c' = y_c (1 + scale)

Points: an n x n grid of pixels (GCPs) and a shifted m x m grid (checkpoints), at heights
cycling over the vendor RPC's height range, intersected with the truth model; measured
pixels carry N(0, sigma_px) noise, surveyed GCP coordinates N(0, sigma_ground) in E, N, U
(checkpoints are exact, so that their errors show the orientation alone). The adjustment of
this control with the vendor geometry and correction blocks starting at zero must recover
the injected corrections.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pbcal.factors.ephemeris import ATTITUDE_CORRECTION, TIME_OFFSET, CorrectedPlatform
from pbcal.factors.frames import TopocentricFrame
from pbcal.factors.interior_correction import FOCAL_PLANE_CORRECTION, CorrectedInterior
from pbcal.factors.sensor_model import ImageModel

from .readers import read_product

ARCSEC = np.pi / 180.0 / 3600.0
PLEIADES_2018 = Path(__file__).resolve().parent / "data" / "PHRDIMAP_P1BP--2018122638935449CP.XML"
# injected truth: bias [rad], drift [rad/s] about the camera axes; dt [s]; across-track scale [-]
TRUTH_ATTITUDE = np.array([4.0, -6.0, 3.0, 0.4, -0.3, 0.2]) * ARCSEC
TRUTH_DT = 0.0
TRUTH_SCALE = 60e-6


@dataclass
class ProductControl:
    image: object                  # MetadataImage
    tau_ref: float                 # epoch of the attitude biases [s from line 0]
    truth: dict                    # results.json name -> true value
    ids: list
    roles: list                    # "GCP" / "checkpoint" per point
    C: np.ndarray                  # measured pbcal pixels (0-based centres)
    L: np.ndarray
    X: np.ndarray                  # surveyed ECEF (GCPs noisy, checkpoints exact)
    sigma_px: float
    sigma_ground: float


def _grid(n, offset, n_columns, n_lines):
    t = 0.01 + 0.98 * (np.arange(n) + offset) / (n - 1 + 2 * offset)      # 1 % inside the image edges
    C, L = np.meshgrid(t * (n_columns - 1), t * (n_lines - 1))
    return C.ravel(), L.ravel()


def simulate_product_control(path=PLEIADES_2018, seed=0, n_gcp=7, n_check=5, sigma_px=0.3, sigma_ground=0.3,
                             attitude=TRUTH_ATTITUDE, dt=TRUTH_DT, scale=TRUTH_SCALE):
    """ProductControl of the product at `path` (module docstring)."""
    im = read_product(path)
    cam = im.model.camera
    tau_ref = 0.5 * (cam.n_lines - 1) * cam.line_period
    model = ImageModel(cam, CorrectedPlatform(im.model.platform, tau_ref), frame=im.model.frame,
                       interior=CorrectedInterior(im.model.interior))
    state = {**im.state, ATTITUDE_CORRECTION: np.asarray(attitude, dtype=float), TIME_OFFSET: np.array([dt]),
             FOCAL_PLANE_CORRECTION: np.array([scale, 0.0])}
    rng = np.random.default_rng(seed)
    rpc = im.rpc
    heights = (rpc.h_off - 0.8 * rpc.h_scale, rpc.h_off, rpc.h_off + 0.8 * rpc.h_scale) if rpc else (0.0, 300.0)
    ids, roles, Cs, Ls, Xs = [], [], [], [], []
    for prefix, n, offset, role in (("G", n_gcp, 0.0, "GCP"), ("K", n_check, 0.5, "checkpoint")):
        C, L = _grid(n, offset, im.n_columns, im.n_lines)
        h = np.resize(np.asarray(heights, dtype=float), C.size)
        X = model.image_to_ground(state, cam.layout.ccd_of_column(C), C, L, height=h)
        ids += [f"{prefix}{i:02d}" for i in range(C.size)]
        roles += [role] * C.size
        Cs.append(C + rng.normal(0.0, sigma_px, C.size))
        Ls.append(L + rng.normal(0.0, sigma_px, C.size))
        if role == "GCP":
            local = TopocentricFrame(np.mean(X, axis=0))
            X = X + rng.normal(0.0, sigma_ground, X.shape) @ local.rotation.T
        Xs.append(X)
    names = ("roll", "pitch", "yaw", "roll_rate", "pitch_rate", "yaw_rate")
    truth = {**{f"attitude_correction.{n}": float(v) for n, v in zip(names, attitude)},
             "time_offset.dt": float(dt), "focal_plane_correction.across_scale": float(scale),
             "focal_plane_correction.across_offset": 0.0}
    return ProductControl(im, tau_ref, truth, ids, roles, np.concatenate(Cs), np.concatenate(Ls), np.concatenate(Xs),
                          sigma_px, sigma_ground)
