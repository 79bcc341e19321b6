"""Conditions of the simulated PRISM scene (scenarios.prism): "ideal" and "paper", and the
PRISM paper's published figures they are compared with (Rodrigues, Mitishita & Ferreira,
"Orientação de imagens PRISM-ALOS utilizando diferentes modelos de plataforma", Tables 4, 5,
8 and 9).

A condition set fixes the factors of the simulation that the paper's real data had and the
"ideal" scene lacks; each "paper" value has a stated source:

- image noise ``sigma_px``: the paper's residual RMSE of the Kepler/J2 models with
  distribution 1 on the backward image (Table 4, experiments 1-4: mean of x_s and y_s
  0.0045 mm = 0.64 px) divided by the expected residual fraction sqrt(r / n) of such an
  adjustment (n = 28 image coordinates, r = 18): sigma = 0.64 px * sqrt(28 / 18) = 0.79 px.
  The paper quotes a measurement precision of 1 px (section 5.2), used as the a-priori
  sigma of the "ideal" scene;
- GCP survey accuracy ``sigma_ground``: 0.5 m (section 5.2: static relative GNSS, "error
  below 0.5 m"), in both conditions;
- attitude: ALOS flies yaw-steered to compensate the Earth's rotation, so that kappa varies
  with the argument of latitude (section 5.1, citing Satoru & Akihiro 2011). The truth's
  orbital frame is built from the Earth-fixed state (scenarios.truth): its x axis follows
  the Earth-fixed velocity, which is parallel to the velocity of the sub-satellite point
  relative to the ground ((R/r)(v_inertial - Omega x X) = (R/r) V_ecef), i.e. the frame is
  the ideally yaw-steered one. The "paper" attitude is that frame plus constant roll and
  pitch pointing offsets drawn once (fixed geometry) from N(0, 0.08 deg), the accuracy of
  ALOS' standard (Earth-sensor) attitude determination (ALOS Data Users Handbook, JAXA,
  Table 7.1-4), and no yaw offset or drift beyond the steering: the crab motion of kappa
  (the paper's ~30"/s backward, ~40"/s nadir, section 6) must come from the orbit and the
  steering. The "ideal" attitude (scenarios.prism.TRUE_ATTITUDE) has offsets of hundredths
  of a degree and an extra yaw drift of 31-38"/s on top of the steering;
- orbit: ALOS-like circular orbit of 691.65 km and 98.16 deg (section 2) integrated with
  J2 and, in the "paper" conditions, the J3 and J4 zonal terms (EGM96);
- GCP layout: scenarios.prism.LAYOUTS ("paper-like" follows the paper's description of
  Figure 2, "well spread" is the ideal scene's).

The view tilts are PRISM's nominal +-23.8 deg (section 2) in both conditions; the ON models
fix omega = 0 and phi = the nominal tilt (section 5.1), while the line of sight at the
scene is tilted further by the Earth's curvature (about 2.7 deg for the backward view).
"""

from dataclasses import dataclass, replace

import numpy as np

from .prism import EXTRAPOLATING, PAPER_LIKE, TRUE_ATTITUDE, WELL_SPREAD, layout_map, simulate_prism_scene
from .sensors import PRISM_PIXEL, VIEWS

# Table 4 (backward view, distribution 1), experiments 1-4: RMSE of the residuals [mm]
TABLE4_KEPLER_D1_RMSE_MM = {1: (0.0049, 0.0048), 2: (0.0051, 0.0044), 3: (0.0041, 0.0044), 4: (0.0041, 0.0043)}
KEPLER_D1_N_OBS, KEPLER_D1_REDUNDANCY = 28, 18        # 14 GCPs x 2 image coordinates; 28 - 10 (K1)
ALOS_ATTITUDE_SIGMA = np.radians(0.08)                 # ALOS Data Users Handbook Table 7.1-4


def paper_sigma_px():
    """Image-measurement sigma [px] implied by the paper's Table 4 residual RMSE (module docstring)."""
    rmse_px = np.mean(list(TABLE4_KEPLER_D1_RMSE_MM.values())) * 1e-3 / PRISM_PIXEL
    return float(rmse_px * np.sqrt(KEPLER_D1_N_OBS / KEPLER_D1_REDUNDANCY))


def alos_attitude():
    """view -> (roll, pitch, yaw, yaw rate) of the "paper" truth: pointing offsets drawn once
    from N(0, ALOS_ATTITUDE_SIGMA) (fixed geometry), no yaw beyond the steering."""
    rng = np.random.default_rng(20081120)
    return {v: (*rng.normal(0.0, ALOS_ATTITUDE_SIGMA, 2), 0.0, 0.0) for v in VIEWS}


@dataclass(frozen=True)
class Conditions:
    """The factors of a simulated PRISM scene (module docstring)."""

    name: str
    sigma_px: float
    sigma_ground: float
    attitude: dict
    layout: str
    j3_j4: bool

    def scene(self, seed):
        return simulate_prism_scene(seed, sigma_px=self.sigma_px, sigma_ground=self.sigma_ground,
                                    attitude=self.attitude, layout=self.layout, j3_j4=self.j3_j4)

    def describe(self):
        """Lines stating the simulation's noise and set-up (for reports)."""
        att = ("yaw-steered orbital frame + roll/pitch pointing offsets from N(0, 0.08 deg), no extra yaw drift"
               if self.attitude is not TRUE_ATTITUDE else
               "yaw-steered orbital frame + offsets of hundredths of a degree + an extra yaw drift of 31-38\"/s")
        return [f"image measurement sigma: {self.sigma_px:.2f} px ({self.sigma_px * PRISM_PIXEL * 1e3:.4f} mm), "
                f"used as the a-priori sigma of the adjustment",
                f"GCP and checkpoint survey sigma (GNSS): {self.sigma_ground:.2f} m per coordinate",
                "satellite GNSS and attitude metadata: used only for initial values, not weighted "
                "(the position-rotation models estimate free parameters)",
                f"attitude truth: {att}",
                f"orbit truth: 691.65 km, 98.16 deg, descending, integrated with J2{' + J3 + J4' if self.j3_j4 else ''}",
                f"GCP layout: {self.layout} ({LAYOUT_WHY[self.layout]}); the 23 points on a jittered 5 x 5 "
                "grid over the scene, rows along track:\n\n" + "".join(f"      {line}\n" for line in layout_map(self.layout))]


LAYOUT_WHY = {
    PAPER_LIKE: "the paper's Figure 2 is not in its text; its distribution 2 'inverts' distribution 1, read as "
                "swapping the roles, and its Kepler and ON results stay within about 1 GSD between the "
                "distributions, so the 9 GCPs of distribution 2 must span the scene: they are the 8 border "
                "sites between the corners and the edge midpoints, plus the centre",
    WELL_SPREAD: "distribution 2 is a 3 x 3 lattice over the whole scene including its corners; distribution 1 "
                 "adds five interior points",
    EXTRAPOLATING: "a what-if, not a reading of the paper: distribution 1 as paper-like, the 9 GCPs of "
                   "distribution 2 over the first three rows only (about 60 % of the scene along track), so "
                   "that the checkpoints of the last rows are extrapolated"}


IDEAL = Conditions("ideal", 1.0, 0.5, TRUE_ATTITUDE, WELL_SPREAD, False)
PAPER = Conditions("paper", paper_sigma_px(), 0.5, alos_attitude(), PAPER_LIKE, True)
CONDITIONS = {c.name: c for c in (PAPER, IDEAL)}
# the factors that differ between the two, by the name a report gives them
FACTORS = {"image noise": "sigma_px", "GCP layout": "layout", "attitude": "attitude", "orbit zonals": "j3_j4"}


def conditions(name):
    try:
        return CONDITIONS[name]
    except KeyError:
        raise ValueError(f"unknown conditions {name!r}; known: {', '.join(CONDITIONS)}") from None


def with_factor(base, factor, source):
    """`base` with one factor taken from `source` (for the one-factor-at-a-time sensitivity)."""
    field = FACTORS[factor]
    return replace(base, name=f"{base.name} with {factor} of {source.name}", **{field: getattr(source, field)})


# The paper's published checkpoint RMSE [m] (X_L, Y_L), Tables 5 (experiments 1-16, backward) and
# 9 (17-32, nadir), and its chi-square (v'Pv, degrees of freedom), Tables 4 and 8.
PUBLISHED_RMSE = {
    1: (1.961, 1.468), 2: (1.948, 1.502), 3: (1.957, 1.101), 4: (1.990, 1.116), 5: (2.714, 2.442),
    6: (2.711, 2.386), 7: (1.834, 2.350), 8: (1.827, 2.452), 9: (1.712, 2.764), 10: (1.718, 2.725),
    11: (1.854, 2.860), 12: (1.862, 2.856), 13: (2.495, 16.190), 14: (2.468, 16.051), 15: (5.158, 3.871),
    16: (5.124, 4.666), 17: (0.937, 1.915), 18: (1.100, 1.923), 19: (1.062, 1.865), 20: (1.125, 1.865),
    21: (1.640, 2.448), 22: (1.614, 1.630), 23: (0.765, 3.007), 24: (0.789, 2.475), 25: (1.712, 2.767),
    26: (1.720, 2.728), 27: (1.857, 2.863), 28: (1.865, 2.859), 29: (2.393, 2.433), 30: (2.191, 2.620),
    31: (5.156, 3.872), 32: (5.122, 4.667)}
PUBLISHED_CHI2 = {
    1: (12.0894, 18), 2: (11.6850, 17), 3: (9.2805, 18), 4: (9.1444, 17), 5: (14.1930, 17), 6: (14.1468, 16),
    7: (7.5052, 15), 8: (7.4527, 14), 9: (9.0213, 8), 10: (9.0050, 7), 11: (10.7892, 8), 12: (10.7891, 7),
    13: (61.4200, 7), 14: (61.2716, 6), 15: (6.9935, 5), 16: (0.1802, 4), 17: (17.6198, 18), 18: (16.9440, 17),
    19: (21.2710, 18), 20: (21.2309, 17), 21: (19.7926, 17), 22: (15.8385, 16), 23: (10.7595, 15),
    24: (9.7775, 14), 25: (9.0213, 8), 26: (9.0050, 7), 27: (10.7892, 8), 28: (10.7891, 7), 29: (8.1828, 7),
    30: (2.6666, 6), 31: (6.9935, 5), 32: (0.1802, 4)}
