"""Simulated on-orbit calibration field for the PRISM nadir camera (the calibration paper
(Rodrigues, "Aspectos teóricos da calibração geométrica em órbita de sensores remotos
imageadores lineares do tipo pushbroom") section 6).

A dense, well distributed set of surveyed points over the scene (default 240: 200 GCPs and
40 checkpoints on a jittered grid, GNSS sigma 0.1 m, targets measured to 0.3 px) seen by
several passes of an ALOS-like orbit: pass 0 near nadir, pass 1 from the adjacent ground
track with the platform rolled so that it sees the same field. The truth is the
orbit-attitude model itself (factors.orbit_attitude with the OA-P trajectory of Eq. 29
fitted to the integrated orbit), with injected errors of the sizes a calibration must find:
principal-point-like CCD shifts a0, b0 of a few pixels, df of tens of micrometres, pixel
size changes py of a relative 1e-5, CCD rotations theta of tens of arcsec, bendings that
move the CCD centres by a fraction of a pixel, radial distortion K1 worth ~0.3 px at the
field edge, boresight errors of tens of arcsec and a lever arm of decimetres. CCD 1 (a full
central CCD) is the datum (a0, b0, py, theta zero), as the calibration paper section 7 requires.

Metadata that a calibration run starts from: orbit data (the trajectory polynomial with
noise of its stated sigmas on the position terms; velocity terms exact, as Eq. 29 fixes
them), star-tracker attitude (roll, pitch, yaw and rates with noise of their sigmas),
laboratory mounting values (truth with noise of MOUNTING_LAB_SIGMA) and nominal interior
values (zero).
`independent_scene` makes a further pass with other attitude errors for validation.
"""

from dataclasses import dataclass, field

import numpy as np

from pbcal.factors.frames import ecef_to_geodetic, geodetic_to_ecef
from pbcal.factors.interior import CCD, INTERIOR, NAMES as IOP_NAMES, interior_state
from pbcal.factors.mounting import MOUNTING
from pbcal.factors.platforms import platform as platform_of
from pbcal.factors.sensor_model import ATTITUDE, TRAJECTORY, ImageModel

from .orbit import alos_like_state, integrate_orbit
from .prism import CENTRE_LAT, CENTRE_LON, terrain_height
from .sensors import prism_camera

ARCSEC = np.radians(1.0 / 3600.0)
PX = 7.1e-6

TRUE_INTERIOR = {"df": 30e-6, "K1": 0.015}
TRUE_CCD = [  # a0 [m], b0 [m], py [m], theta [rad], delta [rad]; CCD 1 is the datum
    (2.1 * PX, -1.4 * PX, 0.9e-5 * PX, 18 * ARCSEC, -3.5e-4),
    (0.0, 0.0, 0.0, 0.0, 4.0e-4),
    (-1.7 * PX, 2.6 * PX, -1.2e-5 * PX, -25 * ARCSEC, 5.0e-4),
    (3.2 * PX, 1.1 * PX, 0.7e-5 * PX, 32 * ARCSEC, -2.5e-4),
]
TRUE_MOUNTING = (30 * ARCSEC, -20 * ARCSEC, 40 * ARCSEC, 0.3, -0.2, 0.4)
MOUNTING_LAB_SIGMA = (300 * ARCSEC,) * 3 + (0.5,) * 3   # laboratory mounting values: bX..bZ, dX..dZ
ORBIT_SIGMA = (0.5, 0.01, 0.001)          # position X0 [m], a [m/s], b [m/s2] of the orbit data
ATTITUDE_SIGMA = (2 * ARCSEC, 0.1 * ARCSEC)  # star tracker: angle, rate


@dataclass
class FieldPass:
    name: str
    platform: object                  # OrbitAttitudePlatform (OA-P)
    truth: dict                       # truth state of the image (all roles)
    orbit_data: np.ndarray            # trajectory parameters from orbit data (noisy positions)
    star_tracker: np.ndarray          # attitude parameters measured by the star tracker
    observations: dict = field(default_factory=dict)   # point (indices), ccd, C, L


@dataclass
class CalibrationField:
    seed: int
    camera: object
    passes: list
    point_ids: list
    X_true: np.ndarray
    X_survey: np.ndarray
    sigma_ground: float
    sigma_px: float
    gcp: list                          # indices of GCPs
    check: list                        # indices of checkpoints
    truth_interior: np.ndarray
    truth_ccds: np.ndarray
    truth_mounting: np.ndarray
    lab_mounting: np.ndarray           # laboratory values: truth + noise of MOUNTING_LAB_SIGMA


def truth_interior(layout):
    s = interior_state(layout)
    iop = s[INTERIOR].copy()
    for k, v in TRUE_INTERIOR.items():
        iop[IOP_NAMES.index(k)] = v
    ccd = s[CCD].copy()
    ccd[:, :5] = np.array(TRUE_CCD)
    return iop, ccd


def _fit_oa_polynomial(arc, t_first, camera):
    """OA-P parameters (Eq. 29) fitted to positions and velocities of the arc over the scene."""
    tau = np.linspace(0.0, camera.n_lines * camera.line_period, 60)
    s = arc.state(t_first + tau)
    basis = np.stack([np.ones_like(tau), tau, tau**2], -1)
    coef = np.linalg.lstsq(basis, s, rcond=None)[0]            # (3, 6)
    return np.concatenate([coef[:, k] for k in range(6)])


def _pass(name, camera, lat_s, lon_s, roll, pitch, yaw, rates, rng):
    state0 = alos_like_state(lat_s, lon_s)
    half = (camera.n_lines - 1) / 2.0 * camera.line_period
    arc = integrate_orbit(state0, 0.0, -half - 5.0, half + 5.0)
    platform = platform_of("OA-P")
    traj = _fit_oa_polynomial(arc, -half, camera)
    att = platform.attitude.initial(roll, pitch, yaw)
    att[[1, 4, 7]] = rates
    iop, ccd = truth_interior(camera.layout)
    truth = {TRAJECTORY: traj, ATTITUDE: att, MOUNTING: np.array(TRUE_MOUNTING), INTERIOR: iop, CCD: ccd}
    orbit = traj.copy()
    for axis in range(3):
        orbit[3 * axis:3 * axis + 3] += rng.normal(0.0, ORBIT_SIGMA)
    star = att.copy()
    star[[0, 3, 6]] += rng.normal(0.0, ATTITUDE_SIGMA[0], 3)
    star[[1, 4, 7]] += rng.normal(0.0, ATTITUDE_SIGMA[1], 3)
    return FieldPass(name, platform, truth, orbit, star)


def _centre_on_field(camera, make, roll):
    """Adjust the roll of a pass so that the field centre falls on the central column."""
    for _ in range(4):
        p = make(roll)
        model = ImageModel(camera, p.platform)
        centre = geodetic_to_ecef(CENTRE_LON, CENTRE_LAT, 390.0)[None]
        _, C, _ = model.ground_to_image(p.truth, centre)
        roll += (C[0] - (camera.layout.n_image_columns - 1) / 2) * camera.pixel_size / camera.focal_length
    return make(roll)


def terrain_points(camera, p, frac):
    """ECEF points on the terrain (scenarios.prism.terrain_height) seen at image fractions
    `frac` (n, 2: line, column) of pass `p`: image-to-ground at a height, iterated on the
    terrain height there (6 fixed-point steps, converged to well below a millimetre)."""
    model = ImageModel(camera, p.platform)
    C = frac[:, 1] * (camera.layout.n_image_columns - 1)
    L = frac[:, 0] * (camera.n_lines - 1)
    ccd = camera.layout.ccd_of_column(C)
    h = np.full(len(C), 390.0)
    for _ in range(6):
        X = model.image_to_ground(p.truth, ccd, C, L, height=h)
        lon, lat, _ = ecef_to_geodetic(X)
        h = terrain_height(lon, lat)
    return geodetic_to_ecef(lon, lat, h)


def simulate_calibration_field(seed=0, n_side=(16, 15), n_check=40, sigma_px=0.3, sigma_ground=0.1,
                               passes=2, camera=None):
    """The calibration field (see module docstring); `seed` drives the noise only. `camera`:
    one with the PRISM nadir focal plane (default that camera; e.g. the PAN band of
    scenarios.multispectral)."""
    camera = prism_camera("nadir") if camera is None else camera
    rng = np.random.default_rng(seed)
    specs = [(0.0, 0.021, -0.014, 0.032, (0.3, -0.2, 36.0)),
             (0.12, 0.0, 0.011, -0.024, (-0.4, 0.25, 29.0))][:passes]
    out = []
    for k, (dlon, roll, pitch, yaw, rates) in enumerate(specs):
        def make(r, k=k, dlon=dlon, pitch=pitch, yaw=yaw, rates=rates):
            return _pass(f"pass{k}", camera, CENTRE_LAT, CENTRE_LON + dlon, r, np.radians(pitch),
                         np.radians(yaw), np.array(rates) * ARCSEC, np.random.default_rng(1000 * seed + k))
        out.append(_centre_on_field(camera, make, np.radians(roll)))
    ref = out[0]
    geo = np.random.default_rng(4242)
    ni, nj = n_side
    ij = np.array([(i, j) for i in range(ni) for j in range(nj)], dtype=float)
    frac = 0.06 + 0.88 * (ij + 0.5 + geo.uniform(-0.3, 0.3, ij.shape)) / np.array([ni, nj])
    X_true = terrain_points(camera, ref, frac)
    n = len(X_true)
    check = sorted(geo.choice(n, n_check, replace=False).tolist())
    gcp = [i for i in range(n) if i not in set(check)]
    X_survey = X_true + rng.normal(0.0, sigma_ground, X_true.shape)
    for p in out:
        observe(camera, p, X_true, sigma_px, rng)
    iop, ccd_truth = truth_interior(camera.layout)
    lab = np.array(TRUE_MOUNTING) + rng.normal(0.0, MOUNTING_LAB_SIGMA)
    return CalibrationField(seed, camera, out, [f"F{i:03d}" for i in range(n)], X_true, X_survey, sigma_ground,
                            sigma_px, gcp, check, iop, ccd_truth, np.array(TRUE_MOUNTING), lab)


def observe(camera, p, X_true, sigma_px, rng):
    """Noisy image measurements of the points that fall in the image of pass `p`."""
    model = ImageModel(camera, p.platform)
    _, Ct, Lt = model.ground_to_image(p.truth, X_true)
    Cm = Ct + rng.normal(0.0, sigma_px, Ct.shape)
    Lm = Lt + rng.normal(0.0, sigma_px, Lt.shape)
    inside = ((Cm >= -0.5) & (Cm <= camera.layout.n_image_columns - 0.5)
              & (Lm >= -0.5) & (Lm <= camera.n_lines - 0.5))
    idx = np.flatnonzero(inside)
    p.observations = dict(point=idx, ccd=camera.layout.ccd_of_column(Cm[idx]), C=Cm[idx], L=Lm[idx])


def independent_scene(fld, seed=0):
    """A further pass over the field with other attitude errors, observed like the others."""
    camera = fld.camera
    rng = np.random.default_rng(10_000 + seed)

    def make(r):
        return _pass("validation", camera, CENTRE_LAT, CENTRE_LON - 0.06, r, np.radians(-0.017),
                     np.radians(0.027), np.array([0.2, 0.3, 41.0]) * ARCSEC, np.random.default_rng(20_000 + seed))
    p = _centre_on_field(camera, make, np.radians(-0.01))
    observe(camera, p, fld.X_true, fld.sigma_px, rng)
    return p
