"""Simulated attitude jitter on a staggered PRISM-like pushbroom (jitter from CCD
parallax).

Focal plane: the PRISM nadir mosaic (scenarios.sensors: 4 CCDs of 4992 detectors, 32
shared detectors between neighbours) with CCDs 1 and 3 staggered along track by
`stagger_lines` pixels (dx_1 = dx_3 = stagger_lines * PS, 100 px = 0.71 mm by default), as
the staggered CCD rows of Pleiades, SPOT 5 HRG and ZY-3 are. A ground point in a 32-column
overlap is seen by both neighbouring CCDs, by the staggered one stagger_lines lines
earlier: the along-track time separation of the pair is dt = stagger_lines * line period
(37 ms by default, Nyquist rate 1 / (2 dt) = 13.5 Hz).

Truth: the PRISM nadir orbit and orbital-frame attitude (scenarios.prism) with a harmonic
jitter (factors.jitter.HarmonicJitter: one sinusoid, or many in a band with random phases
for band-limited random jitter) composed onto its camera rotation. The "metadata"
attitude a product would carry is the smooth truth attitude with small bias and drift
errors (REFERENCE_ERROR), without the jitter (gyros and star trackers low-pass it).

Observations (pbcal pixel convention, Gaussian noise, all observed on the jittered truth):
- GCPs on a 4 x 4 grid (survey sigma 0.3 m, image sigma 0.3 px) and checkpoints;
- tie pairs in the three overlaps every `tie_every` lines: the same point on both CCDs
  (sigma 0.1 px, image matching), its height known from a DEM (E, N, U sigmas 20, 20,
  5 m: without a height the along-track parallax of a 0.37 mrad stereo base is absorbed by
  the point's height, so pitch and yaw jitter would be unobservable);
- noise-free check pairs (every 5th overlap position) for the misregistration.

Band parallax (`simulate_band_jitter_scene`): the multispectral camera of
scenarios.multispectral (PRISM PAN + G, B, NIR, R with the Pleiades-1B layout: the MS bands
trail the PAN by 0.150-0.169 s and each other by 6.5 ms; band alignment nominal, or misaligned) on
the same jittered truth, GCPs in the PAN, and band-to-band tie features measured in the
PAN and every MS band (sigma 0.1 PAN px, 0.05 MS px), DEM heights as above, noise-free
check features for the PAN-to-band misregistration (in PAN pixels).
"""

from dataclasses import dataclass, replace
from functools import lru_cache
from types import SimpleNamespace

import numpy as np

from pbcal.factors.band_alignment import BAND
from pbcal.factors.focal_plane import Camera, CCDLayout
from pbcal.factors.frames import ecef_to_geodetic, enu_axes, geodetic_to_ecef
from pbcal.factors.interior import interior_state
from pbcal.factors.jitter import HarmonicJitter, JitteredPlatform
from pbcal.factors.sensor_model import ImageModel

from .multispectral import SIGMA_MS_PX, SIGMA_PAN_PX, multispectral_camera, observe_bands, true_alignment
from .prism import ARCSEC, place_view, terrain_height
from .sensors import PRISM_FOCAL_LENGTH, PRISM_LINE_PERIOD, PRISM_PIXEL
from .truth import OrbitalTruthPlatform

STAGGER_LINES = 100
REFERENCE_ERROR = (3.0 * ARCSEC, -2.0 * ARCSEC, 4.0 * ARCSEC, 0.5 * ARCSEC)   # roll, pitch, yaw, yaw rate
SIGMA_GCP_PX, SIGMA_TIE_PX, SIGMA_SURVEY_M = 0.3, 0.1, 0.3
DEM_SIGMA_M = np.array([20.0, 20.0, 5.0])
IFOV = PRISM_PIXEL / PRISM_FOCAL_LENGTH            # rad per pixel


def staggered_camera(n_lines, stagger_lines=STAGGER_LINES):
    """PRISM nadir focal plane with CCDs 1 and 3 ahead by `stagger_lines` pixels."""
    base = CCDLayout.mosaic(n_ccd=4, n_detectors=4992, overlap=32, pixel_size=PRISM_PIXEL, n_image_columns=14496)
    dx = tuple(stagger_lines * PRISM_PIXEL * (i % 2) for i in range(base.n_ccd))
    layout = CCDLayout(base.pixel_size, base.n_detectors, base.first_column, base.n_columns, base.first_detector,
                       dx, base.dy)
    return Camera("PRISM-staggered", PRISM_FOCAL_LENGTH, layout, PRISM_LINE_PERIOD, int(n_lines))


def sinusoid(frequency_hz, amplitude_px, phase_deg):
    """HarmonicJitter of one frequency; amplitude_px and phase_deg per axis (roll, pitch, yaw)."""
    return HarmonicJitter(np.asarray(amplitude_px, dtype=float)[None] * IFOV, np.array([float(frequency_hz)]),
                          np.radians(np.asarray(phase_deg, dtype=float))[None])


def band_limited(f_lo, f_hi, rms_px, seed, n=24):
    """Band-limited random jitter: n sinusoids at uniform random frequencies in [f_lo, f_hi]
    with random phases, scaled to an RMS of rms_px per axis (roll, pitch, yaw)."""
    rng = np.random.default_rng(seed)
    f = rng.uniform(f_lo, f_hi, n)
    amp = np.outer(np.ones(n), np.asarray(rms_px, dtype=float) * IFOV * np.sqrt(2.0 / n))
    return HarmonicJitter(amp, f, rng.uniform(0, 2 * np.pi, (n, 3)))


@lru_cache(maxsize=1)
def _nadir():
    return place_view("nadir")


@dataclass
class JitterScene:
    camera: object
    truth_model: ImageModel          # jittered truth
    state: dict                      # interior state (nominal, known)
    reference: object                # metadata platform (smooth attitude with errors, no jitter)
    jitter: HarmonicJitter
    ids: list                        # ground point ids (GCPs, DEM tie points, checkpoints)
    X_true: np.ndarray
    X_survey: np.ndarray
    sigma: np.ndarray                # (n, 3) E, N, U
    gcp_ids: list                    # GCPs and DEM-tied tie points (surveyed points in the graph)
    check_ids: list
    obs: dict                        # point ids, ccd, C, L, sigma, band (None: one band) (measurements)
    check_pairs: dict                # X (m, 3), band, ccd, C, L (m, 2): noise-free pairs (overlaps, bands)


def simulate_jitter_scene(jitter, seed=0, n_lines=4000, tie_every=10, stagger_lines=STAGGER_LINES):
    """The scene of the module docstring; geometry fixed, `seed` drives the noise."""
    nadir = _nadir()
    cam = staggered_camera(n_lines, stagger_lines)
    truth = nadir.truth_model.platform
    model = ImageModel(cam, JitteredPlatform(truth, jitter))
    state = interior_state(cam.layout)
    er, ep, ey, eyr = REFERENCE_ERROR
    reference = OrbitalTruthPlatform("metadata", truth.arc, truth.t_first, truth.roll + er, truth.pitch + ep,
                                     truth.yaw + ey, truth.yaw_rate + eyr, truth.tilt)
    lay = cam.layout
    geo = np.random.default_rng(4242)
    rng = np.random.default_rng(seed)

    def ground(ccd, C, L):
        h = np.full(len(C), 400.0)
        for _ in range(5):
            lon, lat, _ = ecef_to_geodetic(model.image_to_ground(state, ccd, C, L, height=h))
            h = terrain_height(lon, lat)
        return geodetic_to_ecef(lon, lat, h)

    ncol = lay.n_image_columns
    g = (np.arange(4) + 0.5) / 4
    Cg, Lg = np.meshgrid(g * (ncol - 1), g * (n_lines - 1))
    Cc, Lc = geo.uniform(0.03, 0.97, 25) * (ncol - 1), geo.uniform(0.03, 0.97, 25) * (n_lines - 1)
    C = np.concatenate([Cg.ravel(), Cc])
    L = np.concatenate([Lg.ravel(), Lc])
    X_sv = ground(lay.ccd_of_column(C), C, L)
    n_g = Cg.size
    ids = [f"G{i:02d}" for i in range(n_g)] + [f"K{i:02d}" for i in range(len(Cc))]
    Cs, Ls = model.ground_to_ccd(state, X_sv, lay.ccd_of_column(C), C, L)
    ob = dict(ids=list(ids), ccd=list(lay.ccd_of_column(Cs)), C=list(Cs + rng.normal(0, SIGMA_GCP_PX, Cs.size)),
              L=list(Ls + rng.normal(0, SIGMA_GCP_PX, Ls.size)), sigma=[SIGMA_GCP_PX] * Cs.size)
    sigma = [np.full(3, SIGMA_SURVEY_M)] * len(ids)
    X_true, X_survey = [X_sv], [X_sv + rng.normal(0, SIGMA_SURVEY_M, X_sv.shape)]

    lines = np.arange(stagger_lines + 20, n_lines - stagger_lines - 20 - tie_every, tie_every, dtype=float)
    pairs = []
    for a in range(lay.n_ccd - 1):                        # overlap between CCD a and a + 1
        edge = lay.first_column[a + 1] - 0.5
        Ct = edge + geo.uniform(-12, 12, lines.size)
        La = lines + geo.uniform(0, tie_every, lines.size)
        first = np.where(lay.ccd_of_column(Ct) == a, a, a + 1)       # the CCD whose range holds it
        other = np.where(first == a, a + 1, a)
        X = ground(first, Ct, La)
        Cb, Lb = model.ground_to_ccd(state, X, other, Ct, La - stagger_lines * (other % 2 - first % 2))
        pairs.append((X, np.stack([first, other], 1), np.stack([Ct, Cb], 1), np.stack([La, Lb], 1)))
    X, ccd, Cp, Lp = (np.concatenate(p) for p in zip(*pairs))
    check = np.arange(X.shape[0]) % 5 == 4
    tie = ~check
    tid = [f"T{i:05d}" for i in np.flatnonzero(tie)]
    Xt = X[tie]
    noise = np.einsum("nij,nj->ni", enu_axes(Xt), rng.normal(0, 1, Xt.shape) * DEM_SIGMA_M)
    X_true.append(Xt)
    X_survey.append(Xt + noise)
    sigma += [DEM_SIGMA_M] * len(tid)
    for s in range(2):
        ob["ids"] += tid
        ob["ccd"] += list(ccd[tie, s])
        ob["C"] += list(Cp[tie, s] + rng.normal(0, SIGMA_TIE_PX, len(tid)))
        ob["L"] += list(Lp[tie, s] + rng.normal(0, SIGMA_TIE_PX, len(tid)))
        ob["sigma"] += [SIGMA_TIE_PX] * len(tid)
    obs = {k: (np.asarray(v) if k != "ids" else v) for k, v in ob.items()}
    obs["ccd"], obs["band"] = obs["ccd"].astype(int), None
    return JitterScene(cam, model, state, reference, jitter, ids + tid, np.concatenate(X_true),
                       np.concatenate(X_survey), np.array(sigma), ids[:n_g] + tid, ids[n_g:], obs,
                       dict(X=X[check], band=np.zeros_like(ccd[check]), ccd=ccd[check], C=Cp[check], L=Lp[check]))


def simulate_band_jitter_scene(jitter, seed=0, n_lines=4000, n_features=(60, 12), n_check=(12, 6), misaligned=False):
    """The band-parallax scene of the module docstring; geometry fixed, `seed` drives the
    noise. With `misaligned` the MS bands carry the band-alignment truth of
    scenarios.multispectral (true_alignment: shifts of 0.5-1.2 MS pixels, rotations of
    40-90 urad, scale changes of 3e-5 to 1e-4), in scene.state[BAND]; otherwise the alignment is nominal (zero)."""
    nadir = _nadir()
    cam = replace(multispectral_camera(), n_lines=int(n_lines))
    truth = nadir.truth_model.platform
    alignment = true_alignment(cam) if misaligned else np.zeros((len(cam.band_names), 4))
    state = {**interior_state(cam.layout), BAND: alignment}
    er, ep, ey, eyr = REFERENCE_ERROR
    reference = OrbitalTruthPlatform("metadata", truth.arc, truth.t_first, truth.roll + er, truth.pitch + ep,
                                     truth.yaw + ey, truth.yaw_rate + eyr, truth.tilt)
    pas = SimpleNamespace(platform=JitteredPlatform(truth, jitter), truth=state)
    model = ImageModel(cam, pas.platform)
    geo, rng = np.random.default_rng(4343), np.random.default_rng(seed)
    trail = max(b.line_delay for b in cam.bands) / cam.line_period        # PAN lines the last band trails

    def ground(frac):
        C = frac[:, 1] * (cam.layout.n_image_columns - 1)
        L = frac[:, 0] * (n_lines - 1 - trail)
        ccd = cam.layout.ccd_of_column(C)
        h = np.full(len(C), 400.0)
        for _ in range(5):
            lon, lat, _ = ecef_to_geodetic(model.image_to_ground(state, ccd, C, L, height=h))
            h = terrain_height(lon, lat)
        return geodetic_to_ecef(lon, lat, h)

    def grid(shape):
        ij = np.array([(i, j) for i in range(shape[0]) for j in range(shape[1])], dtype=float)
        return 0.02 + 0.96 * (ij + 0.5 + geo.uniform(-0.4, 0.4, ij.shape)) / np.array(shape)
    g = (np.arange(4) + 0.5) / 4
    X_g = ground(np.stack(np.meshgrid(g, g), -1).reshape(-1, 2))
    X_k = ground(geo.uniform(0.03, 0.97, (25, 2)))
    X_f, X_c = ground(grid(n_features)), ground(grid(n_check))
    sig = [SIGMA_PAN_PX] + [SIGMA_MS_PX] * len(cam.bands)
    gk = observe_bands(cam, pas, np.concatenate([X_g, X_k]), sig, rng)
    pan = gk["band"] == 0
    feat = observe_bands(cam, pas, X_f, sig, rng)
    chk = observe_bands(cam, pas, X_c, [1e-12] * len(sig), rng)
    ids = [f"G{i:02d}" for i in range(len(X_g))] + [f"K{i:02d}" for i in range(len(X_k))]
    fid = [f"T{i:05d}" for i in range(len(X_f))]
    point = [ids[i] for i in gk["point"][pan]] + [fid[i] for i in feat["point"]]
    obs = dict(ids=point, **{k: np.concatenate([gk[k2][pan], feat[k2]]) for k, k2 in
                             (("ccd", "ccd"), ("C", "C"), ("L", "L"), ("sigma", "sigma_px"), ("band", "band"))})
    obs["ccd"], obs["band"] = obs["ccd"].astype(int), obs["band"].astype(int)
    noise = np.einsum("nij,nj->ni", enu_axes(X_f), rng.normal(0, 1, X_f.shape) * DEM_SIGMA_M)
    X_true = np.concatenate([X_g, X_k, X_f])
    X_survey = np.concatenate([X_g + rng.normal(0, SIGMA_SURVEY_M, X_g.shape),
                               X_k + rng.normal(0, SIGMA_SURVEY_M, X_k.shape), X_f + noise])
    sigma = np.array([np.full(3, SIGMA_SURVEY_M)] * len(ids) + [DEM_SIGMA_M] * len(fid))
    pairs = {k: [] for k in ("X", "band", "ccd", "C", "L")}
    for p in np.unique(chk["point"]):
        r0 = np.flatnonzero((chk["point"] == p) & (chk["band"] == 0))
        for r in np.flatnonzero((chk["point"] == p) & (chk["band"] > 0)):
            if r0.size:
                pairs["X"].append(X_c[p])
                for k in ("band", "ccd", "C", "L"):
                    pairs[k].append([chk[k][r0[0]], chk[k][r]])
    return JitterScene(cam, model, state, reference, jitter, ids + fid, X_true, X_survey, sigma,
                       ids[:len(X_g)] + fid, ids[len(X_g):], obs, {k: np.array(v) for k, v in pairs.items()})
