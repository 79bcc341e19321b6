"""Simulated ALOS PRISM scene over Presidente Prudente, SP, Brazil (the PRISM paper (Rodrigues,
Mitishita & Ferreira, "Orientação de imagens PRISM-ALOS utilizando diferentes modelos de
plataforma") section 5.2).

Truth: an ALOS-like orbit (691.65 km, 98.16 deg, descending) integrated with J2 in ECEF
(scenarios.orbit); a camera attitude in the orbital frame with offsets of hundredths of a
degree and a yaw (kappa) drift of tens of arcsec/s (scenarios.truth); the PRISM nadir and
backward cameras (scenarios.sensors). 23 ground points on a jittered 5 x 5 grid (minus two)
over the nadir scene, on a smooth terrain of 300-480 m ellipsoidal height, each observed in
every view. GNSS survey coordinates carry 0.5 m noise, image measurements 1 pixel (the
defaults: the "ideal" conditions; scenarios.prism_conditions gives the paper's conditions).
The geometry is fixed; `seed` drives only the noise, so runs are reproducible and the
GCP/checkpoint distributions are the same for all seeds:
    distribution 1: 14 GCP + 9 checkpoints,  distribution 2: 9 GCP + 14 checkpoints,
placed by one of the layouts (LAYOUTS: "well spread", "paper-like", and the what-if
"extrapolating").

Each view has its own orbit arc, placed so that the view's scene is centred on the area
(the backward camera sees it about 46 s after the satellite passed overhead).
"""

from dataclasses import dataclass, field

import numpy as np

from pbcal.factors.frames import TopocentricFrame, ecef_to_geodetic, geodetic_to_ecef
from pbcal.factors.interior import interior_state
from pbcal.factors.sensor_model import ImageModel

from .orbit import alos_like_state, integrate_orbit
from .sensors import VIEWS, prism_camera
from .truth import OrbitalTruthPlatform

CENTRE_LAT, CENTRE_LON = -22.1, -51.4
ARCSEC = np.radians(1.0 / 3600.0)
# true attitude offsets of each view (roll, pitch, yaw [rad], yaw rate [rad/s])
TRUE_ATTITUDE = {
    "nadir": (np.radians(0.021), np.radians(-0.014), np.radians(0.032), 38.0 * ARCSEC),
    "backward": (np.radians(-0.017), np.radians(0.019), np.radians(-0.026), 31.0 * ARCSEC),
}
GRID = [(i, j) for i in range(5) for j in range(5) if (i, j) not in ((2, 1), (2, 3))]
GCP_2 = [(0, 0), (0, 2), (0, 4), (2, 0), (2, 2), (2, 4), (4, 0), (4, 2), (4, 4)]
GCP_1 = GCP_2 + [(1, 1), (1, 3), (3, 1), (3, 3), (1, 2)]
# Layouts of the GCPs of distributions 1 and 2 on the grid (row i along track, column j across).
# "well spread": distribution 2 is a 3 x 3 lattice over the whole scene including its corners,
# distribution 1 adds five interior points. "paper-like": the PRISM paper's Figure 2 is not in
# its text; its section 5.2 says distribution 2 "inverts" distribution 1, read here as swapping
# the roles (the 9 checkpoints of distribution 1 are the 9 GCPs of distribution 2), and its
# Table 9 keeps the Kepler and ON models within about 1 GSD between the distributions on the
# nadir view, so those 9 points must span the scene (a role swap of a border ring of GCPs, with
# a compact control cross in the middle for distribution 2, was tried and makes every model fail
# on distribution 2: K1 about 5 m). They are the 8 border sites between the corners and the
# edge midpoints, plus the centre; the corners, edge midpoints and inner points are distribution 1's.
PAPER_CHECK_1 = [(0, 1), (0, 3), (1, 0), (1, 4), (2, 2), (3, 0), (3, 4), (4, 1), (4, 3)]
# "extrapolating" (a what-if of the sensitivity study, not a reading of the paper): distribution 1
# as "paper-like", the 9 GCPs of distribution 2 over the first three rows only (about 60 % of the
# scene along track), so that its checkpoints in the last rows are extrapolated.
EXTRAPOLATING_2 = [(i, j) for i in (0, 1, 2) for j in (0, 2, 4)]
WELL_SPREAD, PAPER_LIKE, EXTRAPOLATING = "well spread", "paper-like", "extrapolating"
LAYOUTS = {WELL_SPREAD: {1: GCP_1, 2: GCP_2},
           PAPER_LIKE: {1: [p for p in GRID if p not in PAPER_CHECK_1], 2: PAPER_CHECK_1},
           EXTRAPOLATING: {1: [p for p in GRID if p not in PAPER_CHECK_1], 2: EXTRAPOLATING_2}}


def layout_map(layout):
    """Text map of a layout's two distributions on the 5 x 5 grid (rows along track, first line
    at the top; G = GCP, c = checkpoint, . = no point)."""
    lines = ["distribution 1 | distribution 2"]
    for i in range(5):
        cells = [" ".join("." if (i, j) not in GRID else "G" if (i, j) in LAYOUTS[layout][d] else "c"
                          for j in range(5)) for d in (1, 2)]
        lines.append(f"{cells[0]:14s} | {cells[1]}")
    return lines


def terrain_height(lon_deg, lat_deg):
    """Smooth synthetic terrain (ellipsoidal height, m) typical of the region: 300-480 m."""
    x = np.radians(np.asarray(lon_deg) - CENTRE_LON) * 6.0e6
    y = np.radians(np.asarray(lat_deg) - CENTRE_LAT) * 6.4e6
    return (390.0 + 55.0 * np.sin(x / 7000.0 + 0.4) * np.cos(y / 9000.0 - 0.3)
            + 25.0 * np.sin((x + y) / 4000.0))


@dataclass
class SimulatedImage:
    view: str
    camera: object
    truth_model: ImageModel        # physical truth (orbit arc + orbital-frame attitude)
    truth_state: dict
    arc: object                    # OrbitArc of the view
    t_first: float                 # time of line 0 [s] on the arc's time scale
    nominal_rotation: np.ndarray   # camera->ECEF at line 0 without attitude offsets (metadata)

    def ephemeris(self, L):
        """Metadata-like ECEF state (N, 6) at image lines L."""
        return self.arc.state(self.t_first + np.asarray(L, dtype=float) * self.camera.line_period)


@dataclass
class PrismScene:
    seed: int
    images: dict                   # view -> SimulatedImage
    point_ids: list
    X_true: np.ndarray             # (23, 3) ECEF
    X_survey: np.ndarray           # (23, 3) ECEF, with GNSS noise
    sigma_ground: float            # m
    sigma_px: float                # px
    observations: dict             # view -> dict(point=(N,) index, ccd, C, L)
    distributions: dict = field(default_factory=dict)  # 1/2 -> (gcp indices, checkpoint indices)


def _truth_image(view, lat_s, lon_s, attitude=TRUE_ATTITUDE, j3_j4=False):
    camera = prism_camera(view)
    state0 = alos_like_state(lat_s, lon_s)
    half = (camera.n_lines - 1) / 2.0 * camera.line_period
    arc = integrate_orbit(state0, 0.0, -half - 30.0, half + 30.0, j3_j4)
    roll, pitch, yaw, yaw_rate = attitude[view]
    tilt = camera.view_tilt
    platform = OrbitalTruthPlatform(f"truth-{view}", arc, -half, roll, pitch, yaw, yaw_rate, tilt)
    nominal = OrbitalTruthPlatform("nominal", arc, -half, 0.0, 0.0, 0.0, 0.0, tilt).rotation(np.zeros(1))[0]
    model = ImageModel(camera, platform)
    state = interior_state(camera.layout)
    return SimulatedImage(view, camera, model, state, arc, -half, nominal)


def _centre_ground(img, height=390.0):
    cam = img.camera
    C = np.array([(cam.layout.n_image_columns - 1) / 2.0])
    L = np.array([(cam.n_lines - 1) / 2.0])
    ccd = cam.layout.ccd_of_column(C)
    lon, lat, _ = ecef_to_geodetic(img.truth_model.image_to_ground(img.truth_state, ccd, C, L, height=height))
    return np.array([lat[0], lon[0]])


def place_view(view, target_lat=CENTRE_LAT, target_lon=CENTRE_LON, attitude=TRUE_ATTITUDE, j3_j4=False):
    """Truth image of `view` whose centre pixel sees (target_lat, target_lon) (Newton on the
    sub-satellite point of the orbit at the scene's middle line); `attitude`: view ->
    (roll, pitch, yaw [rad], yaw rate [rad/s]) in the orbital frame; `j3_j4`: the orbit
    also carries the J3 and J4 zonal terms."""
    s = np.array([target_lat, target_lon], dtype=float)
    if view == "backward":
        s[0] -= 2.8  # the backward view sees the area after the (descending) pass
    target = np.array([target_lat, target_lon])
    for _ in range(8):
        g = _centre_ground(_truth_image(view, *s, attitude, j3_j4))
        if np.max(np.abs(g - target)) < 1e-7:
            break
        J = np.empty((2, 2))
        for k in range(2):
            ds = np.zeros(2)
            ds[k] = 1e-3
            J[:, k] = (_centre_ground(_truth_image(view, *(s + ds), attitude, j3_j4)) - g) / 1e-3
        s = s - np.linalg.solve(J, g - target)
    return _truth_image(view, *s, attitude, j3_j4)


def simulate_prism_scene(seed=0, views=VIEWS, sigma_px=1.0, sigma_ground=0.5, attitude=TRUE_ATTITUDE,
                         layout=WELL_SPREAD, j3_j4=False):
    """The simulated PRISM scene (see module docstring). Reproducible for a given seed. The
    defaults are the "ideal" conditions; scenarios.prism_conditions names the paper's."""
    if layout not in LAYOUTS:
        raise ValueError(f"unknown GCP layout {layout!r}; known layouts: {', '.join(LAYOUTS)}")
    images = {v: place_view(v, attitude=attitude, j3_j4=j3_j4) for v in views}
    ref = images["nadir"] if "nadir" in images else images[views[0]]
    cam = ref.camera
    geo_rng = np.random.default_rng(20081120)       # fixed geometry
    ij = np.array(GRID, dtype=float)
    frac = 0.07 + 0.86 * (ij + 0.5 + geo_rng.uniform(-0.3, 0.3, ij.shape)) / 5.0
    C = frac[:, 1] * (cam.layout.n_image_columns - 1)
    L = frac[:, 0] * (cam.n_lines - 1)
    ccd = cam.layout.ccd_of_column(C)
    h = np.full(len(C), 390.0)
    for _ in range(6):
        X = ref.truth_model.image_to_ground(ref.truth_state, ccd, C, L, height=h)
        lon, lat, _ = ecef_to_geodetic(X)
        h = terrain_height(lon, lat)
    X_true = geodetic_to_ecef(lon, lat, h)

    rng = np.random.default_rng(seed)
    X_survey = X_true + rng.normal(0.0, sigma_ground, X_true.shape)
    observations = {}
    for v in views:
        img = images[v]
        k, Ct, Lt = img.truth_model.ground_to_image(img.truth_state, X_true)
        inside = (Ct >= -0.5) & (Ct <= img.camera.layout.n_image_columns - 0.5) & (Lt >= -0.5) & (Lt <= img.camera.n_lines - 0.5)
        if not np.all(inside):
            raise RuntimeError(f"simulated points {np.flatnonzero(~inside).tolist()} fall outside the {v} image")
        Cm = Ct + rng.normal(0.0, sigma_px, Ct.shape)
        Lm = Lt + rng.normal(0.0, sigma_px, Lt.shape)
        observations[v] = dict(point=np.arange(len(Ct)), ccd=img.camera.layout.ccd_of_column(Cm), C=Cm, L=Lm)
    ids = [f"P{i:02d}" for i in range(len(GRID))]
    index = {g: n for n, g in enumerate(GRID)}
    dist = {}
    for d, gcp in LAYOUTS[layout].items():
        g = sorted(index[p] for p in gcp)
        dist[d] = (g, [n for n in range(len(GRID)) if n not in g])
    return PrismScene(seed, images, ids, X_true, X_survey, sigma_ground, sigma_px, observations, dist)


def local_frame_at(points_ecef):
    """Local geodetic frame with origin at the mean of the given points (the PRISM paper s. 5.1)."""
    return TopocentricFrame(np.mean(np.asarray(points_ecef, dtype=float), axis=0))
