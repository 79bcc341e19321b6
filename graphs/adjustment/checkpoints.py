"""Checkpoint errors: surveyed points held out of the adjustment, intersected with the
solved (or initial) orientation and compared with their surveyed coordinates in the local
geodetic frame: E, N, U at each checkpoint.

- Single image (``evaluate_checkpoints``): each measurement intersected at the point's own
  height (ECEF models: its ellipsoidal height; local-frame models: its local Z); RMSE E, N
  and the Student t test of the mean error (Rodrigues, Mitishita & Ferreira, "Orientação
  de imagens PRISM-ALOS utilizando diferentes modelos de plataforma", Eq. 24).
- Several images (``multi_image_checkpoints``): the least-squares intersection of all rays
  of a point, argmin_X sum_k |(I - d_k d_k^T)(X - o_k)|^2; 3D errors E, N, U.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from pbcal.factors.collinearity import RAY_CONDITION_LIMIT, intersect_ray_groups
from pbcal.factors.frames import ecef_to_geodetic, enu_axes
from pbcal.factors.platform_models import ECEF

if TYPE_CHECKING:
    from pbcal.factors.sensor_model import ImageModel

    from .ground import GroundPoints, ImageMeasurements

from .statistics import bias_t_test, rmse


@dataclass
class Checkpoints:
    ids: list[str]
    error_enu: np.ndarray            # (n, 3) estimated - surveyed [m], E, N, U at the point
    rmse_e: float
    rmse_n: float
    t_e: float
    t_n: float
    t_critical: float


@dataclass
class MultiImageCheckpoints:
    ids: list[str]                   # checkpoints intersected from two or more rays
    n_rays: np.ndarray
    error_enu: np.ndarray            # (n, 3) multi-image intersection - surveyed [m], E, N, U at the point
    rmse_enu: np.ndarray             # (3,)
    rmse_3d: float                   # sqrt(mean |error|^2)
    per_image: dict[str, Checkpoints]   # image name -> (single-image, own height)
    convergence_deg: np.ndarray      # (n,) largest angle between the point's rays [deg]: the height's lever


def enu_errors(est: npt.ArrayLike, ref: npt.ArrayLike) -> np.ndarray:
    """(n, 3) estimated - surveyed (ECEF) in the geodetic E, N, U axes at each surveyed point
    (factors.frames.enu_axes): the same as in a topocentric frame over one scene, and right for
    points far apart (blocks of several scenes)."""
    return np.einsum("nij,ni->nj", enu_axes(ref), np.asarray(est, dtype=float) - np.asarray(ref, dtype=float))


def evaluate_checkpoints(model: ImageModel, state: Mapping[str, np.ndarray], m: ImageMeasurements, g: GroundPoints,
                         check_ids: Sequence[str], chk_idx: Sequence[int] | np.ndarray,
                         obs_of: Mapping[str, Sequence[int]]) -> Checkpoints:
    """Intersect every checkpoint measurement (m: ImageMeasurements) at the point's own
    height; errors against the surveyed coordinates (g: GroundPoints) in E, N, U at each point."""
    pairs = [(p, i, r) for i, p in zip(chk_idx, check_ids) for r in obs_of.get(p, [])]
    if not pairs:
        raise ValueError("no checkpoint has an image measurement")
    ids = [p for p, _, _ in pairs]
    ref = g.X[[i for _, i, _ in pairs]]
    rows = [r for _, _, r in pairs]
    ccd, C, L = (np.asarray(v)[rows] for v in (m.ccd, m.C, m.L))
    if model.platform.frame == ECEF:
        est = model.image_to_ground(state, ccd, C, L, height=ecef_to_geodetic(ref)[2])
    else:
        local_z = model.frame.from_ecef(ref)[:, 2]
        est = model.frame.to_ecef(model.image_to_ground(state, ccd, C, L, plane_z=local_z))
    err = enu_errors(est, ref)
    t_e, tc = bias_t_test(err[:, 0])
    t_n, _ = bias_t_test(err[:, 1])
    return Checkpoints(ids, err, float(rmse(err[:, 0])), float(rmse(err[:, 1])), t_e, t_n, tc)


def multi_image_checkpoints(rays: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], ground: GroundPoints,
                            check_ids: Sequence[str],
                            per_image: dict[str, Checkpoints]) -> MultiImageCheckpoints | None:
    """`rays`: [(checkpoint index per ray (n,), origins (n, 3), directions (n, 3))] in ECEF;
    None when no checkpoint is seen by two well separated rays."""
    if not rays:
        return None
    g = np.concatenate([r[0] for r in rays])
    d = np.concatenate([r[2] for r in rays])
    X, cond = intersect_ray_groups(g, np.concatenate([r[1] for r in rays]), d, len(check_ids))
    ok = np.isfinite(cond) & (cond < RAY_CONDITION_LIMIT)
    if not np.any(ok):
        return None
    gidx = {p: i for i, p in enumerate(ground.ids)}
    chk_idx = np.array([gidx[p] for p in check_ids], dtype=int)
    ids = [p for p, k in zip(check_ids, ok) if k]
    err = enu_errors(X[ok], ground.X[chk_idx[ok]])
    return MultiImageCheckpoints(ids, np.bincount(g, minlength=len(check_ids))[ok], err, rmse(err),
                                 float(np.sqrt(np.mean(np.sum(err**2, axis=1)))), per_image,
                                 convergence_angles(g, d, len(check_ids))[ok])


def convergence_angles(group: np.ndarray, directions: np.ndarray, n_groups: int) -> np.ndarray:
    """(n_groups,) the largest angle [deg] between a group's first ray and its others (for two
    rays: their intersection angle gamma; 0 for a group of one ray). For two rays each known
    to sigma_r across the ray, the intersection's error along their bisector (the height, for
    rays fore and aft) is sigma_r / (sqrt 2 sin(gamma/2)) and along the base sigma_r /
    (sqrt 2 cos(gamma/2)): the height error over the along-base one is cot(gamma/2) (2.0 at
    53 deg, 104 at 1.1 deg; B/H = 2 tan(gamma/2)), so nearly parallel rays leave U weak.
    Orientation errors common to the rays add to both: graphs.analysis.uncertainty
    propagates them."""
    u = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    first = np.full(n_groups, -1)
    order = np.arange(len(group))[::-1]
    first[group[order]] = order                          # index of each group's first ray
    cos = np.clip(np.einsum("ij,ij->i", u, u[first[group]]), -1.0, 1.0)
    out = np.zeros(n_groups)
    np.maximum.at(out, group, np.degrees(np.arccos(cos)))
    return out
