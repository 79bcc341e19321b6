"""The jitter correction of an image in the assembler: knot variables, the knots' AR(1)
priors from the stated PSD, and the design check (factors.jitter).

Priors (factors.jitter module docstring): with phi = exp(-2 pi f_c Delta_k) and the
stationary sigma^2 = pi S_0 f_c / 2 of the stated PSD,

    c_0 / sigma ~ N(0, I),      (c_{k+1} - phi c_k) / (sigma sqrt(1 - phi^2)) ~ N(0, I),

d rows each (the estimated axes of roll, pitch, yaw); they are the only constraints of the knots (the knot
blocks are free), so they count as prior rows in the redundancy.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, cast

import gtsam
import numpy as np

from pbcal.factors.band_alignment import time_of
from pbcal.factors.jitter import ANGLES, JITTER, check_design, parallax_pairs

from .keys import BlockId, knot_key

if TYPE_CHECKING:
    from pbcal.factors.focal_plane import Camera
    from pbcal.factors.jitter import JitterSeries
    from pbcal.factors.parameters import ParameterBlock
    from pbcal.factors.sensor_model import ImageModel

    from .problem import ImageBlocks
    from .ground import ImageMeasurements
    from .keys import ParameterId


def knot_variables(add: Callable[[BlockId, ParameterBlock], int | None], img: ImageBlocks, j: int,
                   many_images: bool) -> tuple[int, ...]:
    """Register the knot blocks of image `img` (index j) with `add(BlockId, block)`;
    returns their keys (a tuple, in time order)."""
    # a jittered image's knots have free axes (JitterSeries), so each gets a key
    return tuple(cast(int, add(BlockId(JITTER, img.name, knot_key(j, k), many_images, k), b))
                 for k, b in enumerate(cast("JitterSeries", img.jitter).knots))


def _chain_factor(keys: Sequence[int], d: int, phi: float, sigma_w: float) -> gtsam.CustomFactor:
    I = np.eye(d)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
        a, b = values.atVector(keys[0]), values.atVector(keys[1])
        if H is not None:
            H[0], H[1] = -phi * I, I
        return b - phi * a

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(d, sigma_w), list(keys), error)


def knot_priors(graph: gtsam.NonlinearFactorGraph, series: JitterSeries, keys: Sequence[int]) -> int:
    """Add the AR(1) priors of one image's knots (module docstring; d rows each, d the
    estimated axes) to `graph`; returns the prior rows."""
    phi, sigma_w = series.psd.ar1(series.spline.spacing)
    d = series.index.size
    graph.add(gtsam.PriorFactorVector(keys[0], np.zeros(d), gtsam.noiseModel.Isotropic.Sigma(d, series.psd.sigma)))
    for k in range(len(keys) - 1):
        graph.add(_chain_factor(keys[k:k + 2], d, phi, sigma_w))
    return d * len(keys)


def knot_index(parameter_ids: Sequence[ParameterId], image: str, n_knots: int) -> np.ndarray:
    """(n_knots, 3) indices into `parameter_ids` (an adjustment's parameter order) of the
    knots' (roll, pitch, yaw) of `image` (-1 for a fixed axis)."""
    idx = np.full((n_knots, 3), -1)
    for i, p in enumerate(parameter_ids):
        if p.block.kind == JITTER and p.block.owner == image:
            idx[p.block.ccd, ANGLES.index(p.name)] = i
    return idx


def prior_jacobian(series: JitterSeries) -> np.ndarray:
    """(n_knots, n_knots) whitened Jacobian J of one axis' knot priors (module docstring):
    row 0 c_0 / sigma, row k (c_k - phi c_{k-1}) / sigma_w; J'J is the prior's information."""
    phi, sigma_w = series.psd.ar1(series.spline.spacing)
    n = series.spline.n_knots
    J = np.eye(n) / sigma_w
    J[0, 0] = 1.0 / series.psd.sigma
    J[np.arange(1, n), np.arange(n - 1)] = -phi / sigma_w
    return J


def prior_flags(images: Sequence[ImageBlocks], states: Mapping[str, Mapping[str, np.ndarray]], redundancy: int,
                covariance: np.ndarray, parameter_ids: Sequence[ParameterId]) -> list[str]:
    """A remark per jittered image on its knot priors' share of v'Pv: their rows count in the
    redundancy, and for a jitter with the stated PSD they add rows - tr(Lambda P) to v'Pv on
    average (Lambda = J'J the priors' information, P the knots' unscaled covariance, per
    axis); well below that, the jitter is weaker than stated and sigma0^2 is lowered by the
    difference over the redundancy."""
    out: list[str] = []
    for img in images:
        if img.jitter is None:
            continue
        J = prior_jacobian(img.jitter)
        info = J.T @ J                                      # Lambda, the same for every axis
        knots = np.asarray(states[img.name][JITTER], dtype=float)
        rows = vtpv = expected = 0.0
        index = knot_index(parameter_ids, img.name, img.jitter.spline.n_knots)
        for a in img.jitter.index:
            idx = index[:, a]
            r = J @ knots[:, a]
            rows += r.size
            vtpv += float(r @ r)
            expected += r.size - float(np.sum(info * covariance[np.ix_(idx, idx)]))
        out.append(f"image {img.name} jitter: {rows:.0f} knot prior rows count in the redundancy and add v'Pv "
                   f"{vtpv:.1f} (on average {expected:.1f} for a jitter with the stated PSD)"
                   + (f"; the jitter is weaker than stated, which lowers sigma0^2 by {(expected - vtpv) / redundancy:.3f}"
                      if vtpv < 0.5 * expected else ""))
    return out


def check_image(img: ImageBlocks, model: ImageModel, rows: np.ndarray) -> float:
    """Design check of image `img`'s jitter over its measurement rows in the graph;
    returns the smallest along-track time separation of its parallax pairs [s]."""
    tau = observation_tau(model.camera, img.measurements)[rows]
    pairs, _ = parallax_pairs([img.measurements.point_ids[r] for r in rows], tau)
    return check_design(cast("JitterSeries", img.jitter), tau[pairs], what=f"image {img.name} jitter")


def observation_tau(camera: Camera, m: ImageMeasurements) -> np.ndarray:
    """tau (N,) of every measurement of m (ImageMeasurements) in its own band
    (factors.band_alignment.time_of)."""
    return time_of(camera, m.band, np.asarray(m.L, dtype=float))
