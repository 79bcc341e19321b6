"""Simulated block of parallel PRISM triplet passes: several overlapping strips side by side,
each on its own orbit (an ISIS-class network: bench/scale.py's isis-block).

Pass k is scenarios.triplet's strip with the sub-satellite point at arc time 0 shifted by
k * lon_step degrees of longitude (the PRISM swath is ~35 km, 0.34 deg at 22 deg S: the
default step 0.27 deg gives neighbouring passes ~20 % side overlap; scenes 0.9 T apart overlap by 10 %), its own truth orbit,
orbit data and star-tracker metadata. The ground points of all passes are pooled (tie points,
GCPs and checkpoints renamed per pass, "p<k>.<id>") and every point is measured in every image
of every pass whose footprint holds it (triplet.observe, once for the pooled points), so the
tie points in the side overlaps join neighbouring passes.

large_block is the same block at the size of bench/scale.py's block-10m run: about 10 million
observations (module constants LARGE_BLOCK_*).
"""

from dataclasses import dataclass, replace

import numpy as np

from .geodesy import UTM_22S, from_ecef
from .prism import CENTRE_LAT, CENTRE_LON
from .triplet import observe, simulate_triplet_strip
from pbcal.factors.frames import TopocentricFrame


@dataclass
class TripletBlock:
    passes: list                   # triplet.TripletStrip per pass, with the pooled ground and observations


def simulate_block(seed=0, n_passes=5, n_scenes=25, points_per_pass=5200, lon_step=0.27, spacing=0.9,
                   gcp_grid=(2, 2), n_check=20, sigma_px=1.0, sigma_ground=0.5):
    """The block (module docstring): n_passes passes of n_scenes nadir, forward and backward
    scenes (3 n_scenes images each), `points_per_pass` tie points over each pass's nadir scenes."""
    scenes = {"nadir": n_scenes, "forward": list(range(n_scenes)), "backward": list(range(n_scenes))}
    strips = [simulate_triplet_strip(seed + k, n_points=points_per_pass, scenes_of_view=scenes, spacing=spacing,
                                     gcp_grid=gcp_grid, n_check=n_check, sigma_px=sigma_px,
                                     sigma_ground=sigma_ground, centre=(CENTRE_LAT, CENTRE_LON + k * lon_step),
                                     observed=False)
              for k in range(n_passes)]
    ids, X, surveyed, gcp, check = [], [], [], {"rich": [], "poor": [], "none": []}, []
    for k, s in enumerate(strips):
        n0 = len(ids)
        ids += [f"p{k}.{p}" for p in s.point_ids]
        X.append(s.X_true)
        surveyed.append(n0 + np.asarray(s.surveyed))
        for name, members in s.gcp_sets.items():
            gcp[name] += [f"p{k}.{p}" for p in members]
        check += [f"p{k}.{p}" for p in s.check_ids]
    X = np.concatenate(X)
    surveyed = np.concatenate(surveyed)
    rng = np.random.default_rng(seed)
    images = [im for s in strips for im in s.images]
    observe(images, X, rng, sigma_px)
    Xs = X[surveyed]
    lf = TopocentricFrame(Xs.mean(axis=0))
    e, n, h = from_ecef(UTM_22S, lf.to_ecef(lf.from_ecef(Xs) + rng.normal(0.0, sigma_ground, Xs.shape)))
    xyz = np.stack([e, n, h], -1)
    return TripletBlock([replace(s, point_ids=ids, X_true=X, surveyed=surveyed, survey_xyz=xyz, gcp_sets=gcp,
                                 check_ids=check) for s in strips])


# block-10m (bench/scale.py): the isis-block's passes and unknowns per image (an attitude block
# per image, an orbit arc per pass, the interior per camera: 6 non-point unknowns per image) at
# the tie-point density of the strip runs (~2,250 tie points per nadir scene, where isis-block
# has ~210, the density of the ISIS Kaguya network): 14 passes of 56 triplet scenes (2,352
# images, a block of ~450 km x 2,300 km) with ~5.6 observations per point (10 % along-track,
# 20 % side overlap) give ~10.0 M observations of ~1.77 M ground points and 14,208 non-point
# unknowns (2,352 x 6 + 14 x 6 + 3 x 4).
LARGE_BLOCK_PASSES = 14
LARGE_BLOCK_SCENES = 56
LARGE_BLOCK_POINTS_PER_PASS = 126_000


def large_block(scale=1.0, seed=0):
    """The block-10m block (LARGE_BLOCK_*), its tie points scaled by `scale` (the same images
    and non-point unknowns, observations and points ~ scale: bench/scale.py --scale)."""
    if not 0.0 < scale <= 1.0:
        raise ValueError(f"scale must be in (0, 1], got {scale:g}")
    return simulate_block(seed, n_passes=LARGE_BLOCK_PASSES, n_scenes=LARGE_BLOCK_SCENES,
                          points_per_pass=max(1, round(scale * LARGE_BLOCK_POINTS_PER_PASS)))
