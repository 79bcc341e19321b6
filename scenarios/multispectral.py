"""Simulated multispectral pushbroom: a PAN band plus blue, green, red and near-infrared
bands in one focal plane, and an on-orbit band-alignment (ABE) calibration scenario.

Focal plane. The PAN (reference) band is the PRISM nadir camera (scenarios.sensors: f =
1.939 m, 7.1 um pixels, 0.37 ms lines, 4 CCDs). The four multispectral bands follow the
layout of Pleiades-1B, read from the Band_TS time stamps of two Pleiades-1B DIMAP sensor
products (the ORIGIN_TIME of each band's first line against the PAN's): the MS bands trail
the PAN by 1474.6 (green), 1538.6 (blue), 1602.6 (near infrared) and 1666.6 (red) PAN
lines of 0.1034 ms, i.e. they are 64 PAN lines (16 MS lines) apart, in the order G, B,
NIR, R (both products give the same inter-band spacing to 1e-7 s), and each MS pixel is
4 PAN pixels with 4 times the PAN line period. Expressed as along-track angles (lines x
the Pleiades PAN IFOV 13 um / 12.905 m) and carried over to the PRISM-like optics, the
bands lie dx_b = -angle_b f behind the PAN line (a negative x_c is seen later on this
orbit, see tests), about 2.88 to 3.26 mm, and their line delay is the time the ground
takes to cross that angle, angle_b / IFOV_PAN * 0.37 ms (0.150 to 0.169 s; the Pleiades
values, 0.147 to 0.172 s, come from the same altitude). Each MS band has 4 CCDs of 1248
detectors of 28.4 um butted with 8-detector overlaps, 3624 image columns (a quarter of the
PAN's 14496). This is a stated composite: PRISM optics with a Pleiades-like band layout.

Scenario (`simulate_band_field`): the calibration field (scenarios.calibration_field, two
passes) with the PAN band's interior, CCD and mounting truth, plus injected band
misalignments (TRUE_ABE: shifts of 0.5-1.2 MS pixels, rotations of 40-90 urad, scale
changes of 3e-5 to 1e-4). Observations: the surveyed targets in the PAN band (as the
calibration field); natural features (band-to-band observations, no ground coordinates)
measured in the PAN and every MS band of both passes, sigma 0.1 PAN px and 0.05 MS px
(image correlation of well-textured features); independent check features measured the
same way in pass 0 only, kept out of the adjustment, for the registration check.
"""

from dataclasses import dataclass, replace

import numpy as np

from pbcal.factors.band_alignment import BAND
from pbcal.factors.focal_plane import Band, CCDLayout
from pbcal.factors.sensor_model import ImageModel

from .calibration_field import simulate_calibration_field, terrain_points
from .sensors import PRISM_COLUMNS, PRISM_LINE_PERIOD, PRISM_PIXEL, prism_camera

PLEIADES_IFOV = 13e-6 / 12.905                     # PAN detector / focal length [rad]
# band: PAN lines of Pleiades-1B between the PAN's first line and the band's (Band_TS)
PLEIADES_BAND_LINES = {"B": 1538.6, "G": 1474.6, "R": 1666.6, "NIR": 1602.6}
MS_FACTOR = 4                                       # MS pixel and line period / PAN's
MS_PIXEL = MS_FACTOR * PRISM_PIXEL
TRUE_ABE = {   # band: shift_x [MS px], shift_y [MS px], rotation [rad], scale [-]
    "B": (0.8, -0.5, 60e-6, 5e-5),
    "G": (-0.6, 0.9, -40e-6, -8e-5),
    "R": (1.2, 0.3, 90e-6, 3e-5),
    "NIR": (-1.0, -1.1, -70e-6, 1.0e-4),
}
SIGMA_PAN_PX, SIGMA_MS_PX = 0.1, 0.05


PAN_MOSAIC = dict(ccds=4, detectors=4992, overlap=32, image_columns=PRISM_COLUMNS)      # scenarios.sensors
MS_MOSAIC = dict(ccds=4, detectors=1248, overlap=8, image_columns=PRISM_COLUMNS // MS_FACTOR)


def _band_geometry(name, focal_length):
    """(along-track offset dx_b [m], line delay [s]) of an MS band (module docstring)."""
    angle = PLEIADES_BAND_LINES[name] * PLEIADES_IFOV
    return -angle * focal_length, angle / (PRISM_PIXEL / focal_length) * PRISM_LINE_PERIOD


def multispectral_camera():
    """PAN (the PRISM nadir camera) + B, G, R, NIR (module docstring)."""
    pan = prism_camera("nadir")
    bands = []
    for name in PLEIADES_BAND_LINES:
        dx, delay = _band_geometry(name, pan.focal_length)
        layout = CCDLayout.mosaic(MS_MOSAIC["ccds"], MS_MOSAIC["detectors"], MS_MOSAIC["overlap"], MS_PIXEL,
                                  MS_MOSAIC["image_columns"], dx=[dx] * MS_MOSAIC["ccds"])
        bands.append(Band(name, layout, MS_FACTOR * PRISM_LINE_PERIOD, delay))
    return replace(pan, name="MS-sim", bands=tuple(bands), reference_band="PAN")


def sensor_definition():
    """The job-file [sensor] table of multispectral_camera (graphs.jobs)."""
    pan = prism_camera("nadir")
    bands = []
    for name in PLEIADES_BAND_LINES:
        dx, delay = _band_geometry(name, pan.focal_length)
        bands.append(dict(name=name, pixel_size_m=MS_PIXEL, line_period_s=MS_FACTOR * PRISM_LINE_PERIOD,
                          line_delay_s=delay, along_track_offset_m=dx, mosaic=dict(MS_MOSAIC)))
    return dict(name="MS-sim", focal_length_m=pan.focal_length, pixel_size_m=PRISM_PIXEL,
                line_period_s=PRISM_LINE_PERIOD, lines=pan.n_lines, reference_band="PAN", mosaic=dict(PAN_MOSAIC),
                bands=bands)


def true_alignment(camera):
    """(n_bands, 4) band-alignment truth: zero for the PAN, TRUE_ABE in metres for the others."""
    out = np.zeros((len(camera.band_names), 4))
    for b, name in enumerate(camera.band_names[1:], start=1):
        sx, sy, th, s = TRUE_ABE[name]
        out[b] = (sx * MS_PIXEL, sy * MS_PIXEL, th, s)
    return out


@dataclass
class BandField:
    field: object                     # calibration_field.CalibrationField (PAN targets)
    camera: object
    truth_alignment: np.ndarray       # (n_bands, 4)
    feature_ids: list                 # natural features (tie points across bands)
    X_features: np.ndarray
    check_ids: list                   # independent check features (pass 0, not adjusted)
    X_check: np.ndarray
    features: dict                    # pass name -> {point, band, ccd, C, L, sigma_px} rows
    check: dict                       # {point, band, ccd, C, L, sigma_px} of the check features (pass 0)



def observe_bands(camera, p, X, sigmas, rng):
    """Noisy measurements of points X in every band of pass `p` (those inside the band's
    image): {point, band, ccd, C, L, sigma_px} rows, band-major."""
    model = ImageModel(camera, p.platform)
    rows = {k: [] for k in ("point", "band", "ccd", "C", "L", "sigma_px")}
    for b in range(len(camera.band_names)):
        bm = model.band_model(b)
        cam = bm.camera
        _, Ct, Lt = bm.ground_to_image(p.truth, X)
        s = sigmas[b]
        Cm, Lm = Ct + rng.normal(0.0, s, Ct.shape), Lt + rng.normal(0.0, s, Lt.shape)
        ok = np.flatnonzero((Cm >= -0.5) & (Cm <= cam.layout.n_image_columns - 0.5)
                            & (Lm >= -0.5) & (Lm <= cam.n_lines - 0.5))
        for k, v in (("point", ok), ("band", np.full(ok.size, b)), ("ccd", cam.layout.ccd_of_column(Cm[ok])),
                     ("C", Cm[ok]), ("L", Lm[ok]), ("sigma_px", np.full(ok.size, s))):
            rows[k].append(v)
    return {k: np.concatenate(v) for k, v in rows.items()}


def simulate_band_field(seed=0, n_features=(10, 12), n_check=(6, 8), n_side=(8, 8), n_check_targets=10):
    """The ABE calibration scenario (module docstring); `seed` drives the noise only."""
    camera = multispectral_camera()
    fld = simulate_calibration_field(seed, n_side=n_side, n_check=n_check_targets, camera=camera)
    abe = true_alignment(camera)
    for p in fld.passes:
        p.truth[BAND] = abe
    geo = np.random.default_rng(777)
    rng = np.random.default_rng(50_000 + seed)
    sig = [SIGMA_PAN_PX] + [SIGMA_MS_PX] * len(camera.bands)

    def grid(shape, inset):
        ni, nj = shape
        ij = np.array([(i, j) for i in range(ni) for j in range(nj)], dtype=float)
        return inset + (1 - 2 * inset) * (ij + 0.5 + geo.uniform(-0.35, 0.35, ij.shape)) / np.array([ni, nj])
    ref = fld.passes[0]
    X_feat = terrain_points(camera, ref, grid(n_features, 0.08))
    X_chk = terrain_points(camera, ref, grid(n_check, 0.12))
    features = {p.name: observe_bands(camera, p, X_feat, sig, rng) for p in fld.passes}
    check = observe_bands(camera, ref, X_chk, sig, rng)
    return BandField(fld, camera, abe, [f"N{i:03d}" for i in range(len(X_feat))], X_feat,
                     [f"K{i:03d}" for i in range(len(X_chk))], X_chk, features, check)
