"""Simulated PRISM triplet strip: forward / nadir / backward images of consecutive scenes on ONE pass.

Geometry (truth):
- one ALOS-like orbit (scenarios.orbit.alos_like_state over the Presidente Prudente area),
  propagated with factors.orbit_arc.OrbitArcPropagator (two-body + J2); arc time t = 0 is the
  middle line of nadir scene 0; the truth orbit variable is its ECEF state p at t = 0;
- cameras: PRISM nadir (tilt 0), backward (+23.8 deg) and forward (-23.8 deg, pbcal's
  active sense: R_Y(+tilt) turns the boresight -z_c towards -x_o, i.e. behind; see
  scenarios.sensors), the same focal-plane layout for all three;
- nadir scene s has its middle line at t = s * spacing * T (T = 16000 lines * 0.37 ms,
  spacing 0.9: consecutive scenes overlap by 10 %); the forward (backward) image of scene s
  is placed, by Newton on its first-line time, so that its middle line sees the ground seen
  by the nadir middle line (about 45 s earlier / later);
- the truth sensor model is the orbit-attitude model (factors.orbit_attitude) with the shared
  orbit as its trajectory (ArcOATrajectory below): R = R_O(X, V) R_Z(yaw) R_Y(pitch) R_X(roll),
  mounting zero, attitude a 1st-order polynomial in tau (pitch0 includes the view tilt);
- interior (per camera): principal point x0, y0 of a few pixels, df of tens of micrometres,
  radial K1; CCD blocks nominal;
- ground: `n_points` tie points uniform over the nadir scenes on the terrain of
  scenarios.prism.terrain_height, a rich GCP set (a jittered 4 x 3 grid per nadir scene: 24 for two scenes), a poor set
  (4 points crowded in one corner of scene 0) and checkpoints on a jittered grid; every point
  is measured in every image whose footprint contains it (1 px noise in the focal plane), surveyed points carry
  GNSS noise (0.5 m per E, N, U) and are delivered in a projected CRS (UTM 22S / SIRGAS 2000,
  ellipsoidal heights) to exercise the CRS path of the strip builder.
Metadata: orbit data = the truth epoch state + noise (ORBIT_SIGMA); star tracker = truth
attitude + noise (ATTITUDE_SIGMA); nominal interior (zero).
The geometry is fixed for every seed; `seed` drives only the noise.
"""

from dataclasses import dataclass, field

import numpy as np

from pbcal.factors.focal_plane import Camera, in_image
from pbcal.factors.frames import TopocentricFrame, ecef_to_geodetic, geodetic_to_ecef
from pbcal.factors.interior import CCD, INTERIOR, NAMES as IOP_NAMES, ccd_blocks, interior_block
from pbcal.factors.mounting import MOUNTING
from pbcal.factors.orbit_arc import ArcOATrajectory, OrbitArcPropagator
from pbcal.factors.orbit_attitude import OrbitAttitudePlatform
from pbcal.factors.sensor_model import ATTITUDE, TRAJECTORY, ImageModel

from .geodesy import UTM_22S, from_ecef
from .orbit import alos_like_state
from .prism import CENTRE_LAT, CENTRE_LON, terrain_height
from .sensors import PRISM_TILT_DEG, prism_camera

ARCSEC = np.radians(1.0 / 3600.0)
TRIPLET_VIEWS = ("forward", "nadir", "backward")
VIEW_TILT = {"forward": -np.radians(PRISM_TILT_DEG), "nadir": 0.0, "backward": np.radians(PRISM_TILT_DEG)}
ORBIT_SIGMA = (2.0, 2.0, 2.0, 2e-3, 2e-3, 2e-3)        # orbit data: epoch position [m], velocity [m/s]
ATTITUDE_SIGMA = (2.0 * ARCSEC, 0.1 * ARCSEC)           # star tracker: angles [rad], rates [rad/s]
VIEW_PAD = 15.0                                        # [s] of arc time around each image (line searches)
TRUE_INTERIOR = {  # x0 [m], y0 [m], df [m], K1 [m^-2]
    "forward": (1.5 * 7.1e-6, -0.8 * 7.1e-6, 25e-6, 0.012),
    "nadir": (-0.9 * 7.1e-6, 1.2 * 7.1e-6, -18e-6, 0.015),
    "backward": (0.6 * 7.1e-6, 1.9 * 7.1e-6, 32e-6, 0.010),
}
FREE_INTERIOR = ("x0", "y0", "df", "K1")


def triplet_camera(view):
    """PRISM camera of a triplet view; the forward camera mirrors the backward tilt."""
    if view == "forward":
        cam = prism_camera("nadir")
        return Camera("PRISM-forward", cam.focal_length, cam.layout, cam.line_period, cam.n_lines,
                      VIEW_TILT["forward"])
    if view not in TRIPLET_VIEWS:
        raise ValueError(f"unknown triplet view {view!r}; known views: {', '.join(TRIPLET_VIEWS)}")
    return prism_camera(view)


def arc_platform(propagator, t_first, camera, pad=VIEW_PAD, name="arc"):
    """Orbit-attitude platform of an image whose line 0 is at arc time t_first, on `propagator`."""
    T = camera.n_lines * camera.line_period
    view = propagator.trajectory(offset=t_first, t_start=t_first - pad, t_end=t_first + T + pad)
    return OrbitAttitudePlatform(name, ArcOATrajectory(view))


@dataclass
class TripletImage:
    name: str                      # e.g. "nadir1"
    view: str
    scene: int
    camera: object
    t_first: float                 # arc time of line 0 [s]
    truth_model: ImageModel
    truth_state: dict              # TRAJECTORY (epoch state), ATTITUDE (9), MOUNTING, INTERIOR, CCD
    star_tracker: np.ndarray       # attitude metadata (9,)
    observations: dict = field(default_factory=dict)   # point (index), ccd, C, L


@dataclass
class TripletStrip:
    seed: int
    propagator: OrbitArcPropagator
    p_true: np.ndarray             # truth epoch state (6,)
    orbit_data: np.ndarray         # metadata epoch state (6,)
    images: list
    point_ids: list
    X_true: np.ndarray             # (n, 3) ECEF
    surveyed: np.ndarray           # indices of surveyed points (GCP candidates + checkpoints)
    survey_crs: str
    survey_xyz: np.ndarray         # (n_surveyed, 3) easting, northing, ellipsoidal height (noisy)
    sigma_ground: float
    sigma_px: float
    gcp_sets: dict                 # "rich" / "poor" / "none" -> list of point ids
    check_ids: list
    interior_truth: dict           # view -> INTERIOR vector (10,)


def _attitude_truth(rng, tilt):
    r = rng.uniform(-0.03, 0.03, 3)
    rates = rng.uniform(-40, 40, 3) * ARCSEC * np.array([0.2, 0.2, 1.0])
    return np.array([np.radians(r[0]), rates[0], 0.0, tilt + np.radians(r[1]), rates[1], 0.0,
                     np.radians(r[2]), rates[2], 0.0])


def _image(prop, view, t_first, attitude, interior):
    cam = triplet_camera(view)
    platform = arc_platform(prop, t_first, cam, name=f"truth-{view}")
    state = {TRAJECTORY: None, ATTITUDE: attitude, MOUNTING: np.zeros(6), INTERIOR: interior,
             CCD: np.stack([b.values for b in ccd_blocks(cam.layout)])}
    return cam, ImageModel(cam, platform), state


def _centre(cam):
    C = np.array([(cam.layout.n_image_columns - 1) / 2.0])
    return cam.layout.ccd_of_column(C), C, np.array([(cam.n_lines - 1) / 2.0])


FOOTPRINT_HEIGHT_M = 390.0      # height of the footprint quadrilateral (the terrain's mean)
FOOTPRINT_MARGIN_M = 1500.0     # ... grown by this on every side


def _footprint_corners(model, state):
    """ECEF corners (4, 3) of the image footprint at FOOTPRINT_HEIGHT_M (first line: columns 0
    and n-1, then the last line: columns n-1 and 0)."""
    cam = model.camera
    nc, nl = cam.layout.n_image_columns - 1, cam.n_lines - 1
    C = np.array([0.0, nc, nc, 0.0])
    L = np.array([0.0, 0.0, nl, nl])
    return model.image_to_ground(state, cam.layout.ccd_of_column(C), C, L, height=FOOTPRINT_HEIGHT_M)


def _in_footprint(corners, X, margin_m=FOOTPRINT_MARGIN_M):
    """Points (ECEF) inside the footprint quadrilateral `corners` (4, 3), grown by margin_m:
    inside all four edge half-planes in the corners' topocentric plane."""
    frame = TopocentricFrame(corners.mean(axis=0))
    q = frame.from_ecef(corners)[:, :2]
    p = frame.from_ecef(X)[:, :2]
    area = np.sum(q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1])
    inside = np.ones(len(p), bool)
    for k in range(4):
        a, b = q[k], q[(k + 1) % 4]
        e = b - a
        cross = (e[0] * (p[:, 1] - a[1]) - e[1] * (p[:, 0] - a[0])) * np.sign(area)
        inside &= cross / np.linalg.norm(e) > -margin_m
    return inside


class _LatitudeIndex:
    """The points (ECEF) sorted by geodetic latitude, for the candidates of a footprint: the
    points in the latitude / longitude box of its corners grown by PAD_M (more than the
    footprint margin, its mitred corners and the box's metres-to-degrees rounding), in
    ascending point order. One sort for the block, then a binary search and one comparison
    per candidate per image instead of a footprint test of every point in every image."""

    PAD_M = 4.0 * FOOTPRINT_MARGIN_M
    METRES_PER_DEG = 111.0e3        # of latitude (a lower bound)

    def __init__(self, X):
        self.lon, lat, _ = ecef_to_geodetic(X)
        self.order = np.argsort(lat, kind="stable")
        self.lat_sorted = lat[self.order]

    def candidates(self, corners):
        lon, lat, _ = ecef_to_geodetic(corners)
        pad = self.PAD_M / self.METRES_PER_DEG
        a, b = np.searchsorted(self.lat_sorted, [lat.min() - pad, lat.max() + pad])
        idx = self.order[a:b]
        pad_lon = pad / np.cos(np.radians(np.max(np.abs(lat)) + pad))
        idx = idx[(self.lon[idx] >= lon.min() - pad_lon) & (self.lon[idx] <= lon.max() + pad_lon)]
        return np.sort(idx)


def observe(images, X_true, rng, sigma_px):
    """Measure the points X_true (ECEF) in every image whose footprint holds them (sets each
    image's `observations`): truth projection, noise of sigma_px pixels in the focal plane,
    only measurements inside the image. The footprint test runs on the candidates of a
    latitude index (_LatitudeIndex), so a block of millions of points costs per image only its
    own neighbourhood."""
    index = _LatitudeIndex(X_true)
    for im in images:
        corners = _footprint_corners(im.truth_model, im.truth_state)
        cand = index.candidates(corners)
        inside = cand[_in_footprint(corners, X_true[cand])]
        k, Ct, Lt = im.truth_model.ground_to_image(im.truth_state, X_true[inside])
        ok = ((Ct >= 0.5) & (Ct <= im.camera.layout.n_image_columns - 1.5)
              & (Lt >= 0.5) & (Lt <= im.camera.n_lines - 1.5))
        pts = inside[ok]
        # noise of sigma_px pixels in the focal plane (the factor's isotropic sigma): columns
        # directly, lines through the along-track line rate of the view (a tilted view moves
        # ~cos^2(tilt) pixel per line)
        rate = im.truth_model.predicted_line_rate(im.truth_state, Lt[ok], X_true[pts])[:, 0]
        Cm = Ct[ok] + rng.normal(0.0, sigma_px, pts.size)
        Lm = Lt[ok] + rng.normal(0.0, sigma_px, pts.size) * im.camera.pixel_size / np.abs(rate)
        # only measurements inside the image (the readers' rule, ground.validate_measurements):
        # the noise can carry a point imaged near an edge outside it
        keep = in_image(im.camera, Cm, Lm)
        Cm, Lm = Cm[keep], Lm[keep]
        im.observations = dict(point=pts[keep], ccd=im.camera.layout.ccd_of_column(Cm), C=Cm, L=Lm)


def simulate_triplet_strip(seed=0, n_scenes=2, views=TRIPLET_VIEWS, n_points=2000, scenes_of_view=None,
                           spacing=0.9, gcp_grid=(4, 3), n_check=30, sigma_px=1.0, sigma_ground=0.5,
                           centre=(CENTRE_LAT, CENTRE_LON), observed=True):
    """The simulated strip (module docstring). `scenes_of_view` {view: number of scenes or list of
    scene indices} overrides n_scenes per view; the nadir view must have scenes 0..n-1 (bench:
    nadir 4, forward [0, 1, 2], backward [1, 2, 3] = 10 images); `centre` (lat, lon) [deg]: the
    sub-satellite point of the orbit at arc time 0 (scenarios.block: parallel passes);
    `observed` False: no image observations (scenarios.block measures the pooled points of all
    passes once; the metadata noise then comes first in the seed's stream)."""
    for v in views:
        if v not in TRIPLET_VIEWS:
            raise ValueError(f"unknown triplet view {v!r}; known views: {', '.join(TRIPLET_VIEWS)}")
    scenes_of_view = scenes_of_view or {v: n_scenes for v in views}
    scenes_of_view = {v: list(range(s)) if np.isscalar(s) else [int(k) for k in s] for v, s in scenes_of_view.items()}
    if "nadir" not in scenes_of_view:
        raise ValueError("the nadir view defines the scene grid; give its scenes")
    n_max = max(scenes_of_view["nadir"]) + 1
    if sorted(scenes_of_view["nadir"]) != list(range(n_max)) or any(
            k < 0 or k >= n_max for v in scenes_of_view for k in scenes_of_view[v]):
        raise ValueError(f"nadir scenes must be 0..n-1 and the other views' scenes among them: {scenes_of_view}")
    geo = np.random.default_rng(20261213)          # fixed geometry
    cam_n = triplet_camera("nadir")
    T = cam_n.n_lines * cam_n.line_period
    half = (cam_n.n_lines - 1) / 2.0 * cam_n.line_period
    p_true = alos_like_state(*centre)
    prop = OrbitArcPropagator(-half - 60.0 - VIEW_PAD, (n_max - 1) * spacing * T + half + 60.0 + VIEW_PAD)
    interior = {}
    for v in TRIPLET_VIEWS:
        b = interior_block(dict(zip(FREE_INTERIOR, TRUE_INTERIOR[v])))
        interior[v] = b.values
    images = []
    order = [v for v in TRIPLET_VIEWS if v in scenes_of_view]
    nadir_centre = {}
    for s in range(n_max):
        t0 = s * spacing * T - half
        cam, model, st = _image(prop, "nadir", t0, _attitude_truth(geo, 0.0), interior["nadir"])
        st[TRAJECTORY] = p_true
        nadir_centre[s] = (t0, st, model.image_to_ground(st, *_centre(cam), height=390.0))
    for v in order:
        for s in scenes_of_view[v]:
            if v == "nadir":
                t0, st, _ = nadir_centre[s]
                cam, model, _ = _image(prop, v, t0, st[ATTITUDE], interior[v])
            else:
                att = _attitude_truth(geo, VIEW_TILT[v])
                G = nadir_centre[s][2]
                t0 = nadir_centre[s][0] + np.sign(VIEW_TILT[v]) * 45.5
                for _ in range(6):
                    cam, model, st = _image(prop, v, t0, att, interior[v])
                    st[TRAJECTORY] = p_true
                    _, _, L = model.ground_to_image(st, G)
                    step = (L[0] - (cam.n_lines - 1) / 2.0) * cam.line_period
                    t0 += step
                    if abs(step) < 1e-6:
                        break
                cam, model, st = _image(prop, v, t0, att, interior[v])
            st[TRAJECTORY] = p_true
            images.append(TripletImage(f"{v}{s}", v, s, cam, t0, model, st, None))

    # ground points: tie points over the nadir scenes, GCP grid, checkpoints
    nadirs = [im for im in images if im.view == "nadir"]
    nc, nl = cam_n.layout.n_image_columns - 1, cam_n.n_lines - 1

    def on_ground(im, C, L):
        ccd = cam_n.layout.ccd_of_column(C)
        h = np.full(len(C), 390.0)
        for _ in range(6):
            lon, lat, _ = ecef_to_geodetic(im.truth_model.image_to_ground(im.truth_state, ccd, C, L, height=h))
            h = terrain_height(lon, lat)
        return geodetic_to_ecef(lon, lat, h)

    X_tie = []
    per = np.diff(np.linspace(0, n_points, len(nadirs) + 1).astype(int))
    for im, k in zip(nadirs, per):
        X_tie.append(on_ground(im, geo.uniform(0.02, 0.98, k) * nc, geo.uniform(0.02, 0.98, k) * nl))
    # rich GCP set: a jittered grid per nadir scene
    gi, gj = gcp_grid
    frac_c = np.linspace(0.06, 0.94, gj)
    rows = np.linspace(0.06, 0.94, gi)
    Xg = []
    for im in nadirs:
        Cg, Lg = np.meshgrid(frac_c * nc, rows * nl)
        Cg = Cg.ravel() + geo.uniform(-100, 100, Cg.size)
        Lg = Lg.ravel() + geo.uniform(-100, 100, Lg.size)
        Xg.append(on_ground(im, Cg, Lg))
    Xg = np.concatenate(Xg)
    m = int(np.ceil(np.sqrt(n_check / len(nadirs))))
    Xc = []
    for im in nadirs:
        Cc, Lc = np.meshgrid(np.linspace(0.12, 0.88, m) * nc, np.linspace(0.12, 0.88, m) * nl)
        Xc.append(on_ground(im, Cc.ravel() + geo.uniform(-400, 400, Cc.size),
                            Lc.ravel() + geo.uniform(-400, 400, Lc.size)))
    Xc = np.concatenate(Xc)[:n_check]
    im0 = nadirs[0]
    Cp = np.array([0.05, 0.12, 0.08, 0.16]) * nc
    Lp = np.array([0.05, 0.09, 0.15, 0.12]) * nl
    Xp = on_ground(im0, Cp, Lp)
    X_true = np.concatenate(X_tie + [Xg, Xp, Xc])
    n_tie = sum(len(x) for x in X_tie)
    ids = ([f"T{i:05d}" for i in range(n_tie)] + [f"G{i:02d}" for i in range(len(Xg))]
           + [f"Q{i}" for i in range(len(Xp))] + [f"K{i:02d}" for i in range(len(Xc))])
    surveyed = np.arange(n_tie, len(ids))

    rng = np.random.default_rng(seed)
    if observed:
        observe(images, X_true, rng, sigma_px)
    for im in images:
        noise = rng.normal(0.0, 1.0, 9) * np.array([ATTITUDE_SIGMA[0], ATTITUDE_SIGMA[1], 0.0] * 3)
        im.star_tracker = im.truth_state[ATTITUDE] + noise
    orbit_data = p_true + rng.normal(0.0, 1.0, 6) * np.array(ORBIT_SIGMA)
    # survey: GNSS noise in E, N, U, delivered in UTM 22S + ellipsoidal height
    Xs = X_true[surveyed]
    lf = TopocentricFrame(Xs.mean(axis=0))
    Xs_noisy = lf.to_ecef(lf.from_ecef(Xs) + rng.normal(0.0, sigma_ground, Xs.shape))
    e, n, h = from_ecef(UTM_22S, Xs_noisy)
    gcp_sets = {"rich": [p for p in ids if p.startswith("G")], "poor": [p for p in ids if p.startswith("Q")],
                "none": []}
    return TripletStrip(seed, prop, p_true, orbit_data, images, ids, X_true, surveyed, "EPSG:31982",
                        np.stack([e, n, h], -1), sigma_ground, sigma_px, gcp_sets,
                        [p for p in ids if p.startswith("K")], interior)


__all__ = ["simulate_triplet_strip", "observe", "TripletStrip", "TripletImage", "arc_platform",
           "triplet_camera", "TRIPLET_VIEWS", "ORBIT_SIGMA", "ATTITUDE_SIGMA", "FREE_INTERIOR", "IOP_NAMES"]
