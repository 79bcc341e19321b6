"""The jitter correction of an image in the assembler: knot variables, the knots' AR(1)
priors from the stated PSD, and the design check (factors.jitter).

Priors (factors.jitter module docstring): with phi = exp(-2 pi f_c Delta_k) and the
stationary sigma^2 = pi S_0 f_c / 2 of the stated PSD,

    c_0 / sigma ~ N(0, I),      (c_{k+1} - phi c_k) / (sigma sqrt(1 - phi^2)) ~ N(0, I),

d rows each (the estimated axes of roll, pitch, yaw); they are the only constraints of the knots (the knot
blocks are free), so they count as prior rows in the redundancy.
"""

import gtsam
import numpy as np

from pbcal.factors.band_alignment import time_of
from pbcal.factors.jitter import JITTER, check_design, parallax_pairs

from .keys import BlockId, block_label, knot_key


def knot_variables(add, img, j, many_images):
    """Register the knot blocks of image `img` (index j) with `add(BlockId, block)`;
    returns their keys (a tuple, in time order)."""
    return tuple(add(BlockId(JITTER, img.name, knot_key(j, k), block_label(JITTER, img.name, many_images, k), k), b)
                 for k, b in enumerate(img.jitter.knots))


def _chain_factor(keys, d, phi, sigma_w):
    I = np.eye(d)

    def error(this, values, H):
        a, b = values.atVector(keys[0]), values.atVector(keys[1])
        if H is not None:
            H[0], H[1] = -phi * I, I
        return b - phi * a

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(d, sigma_w), list(keys), error)


def knot_priors(graph, series, keys):
    """Add the AR(1) priors of one image's knots (module docstring; d rows each, d the
    estimated axes) to `graph`; returns the prior rows."""
    phi, sigma_w = series.psd.ar1(series.spline.spacing)
    d = series.index.size
    graph.add(gtsam.PriorFactorVector(keys[0], np.zeros(d), gtsam.noiseModel.Isotropic.Sigma(d, series.psd.sigma)))
    for k in range(len(keys) - 1):
        graph.add(_chain_factor(keys[k:k + 2], d, phi, sigma_w))
    return d * len(keys)


def prior_share(series, knots):
    """(rows, v'Pv) of the knots' AR(1) priors (module docstring) at knots (n_knots, 3)."""
    phi, sigma_w = series.psd.ar1(series.spline.spacing)
    c = np.asarray(knots, dtype=float)[:, series.index]
    return c.size, float(np.sum((c[0] / series.psd.sigma) ** 2) + np.sum(((c[1:] - phi * c[:-1]) / sigma_w) ** 2))


def prior_flags(images, states, redundancy):
    """A remark per jittered image on its knot priors' share of v'Pv: their rows count in
    the redundancy and add about their number to v'Pv when the jitter has the stated PSD;
    well below it, the jitter is weaker than stated and sigma0^2 is lowered by the
    difference over the redundancy."""
    out = []
    for img in images:
        if img.jitter is None:
            continue
        rows, vtpv = prior_share(img.jitter, states[img.name][JITTER])
        out.append(f"image {img.name} jitter: {rows} knot prior rows count in the redundancy and add v'Pv "
                   f"{vtpv:.1f} (about {rows} for a jitter with the stated PSD)"
                   + (f"; the jitter is weaker than stated, which lowers sigma0^2 by {(rows - vtpv) / redundancy:.3f}"
                      if vtpv < 0.5 * rows else ""))
    return out


def check_image(img, model, rows):
    """Design check of image `img`'s jitter over its measurement rows in the graph;
    returns the smallest along-track time separation of its parallax pairs [s]."""
    tau = observation_tau(model.camera, img.measurements)[rows]
    pairs, _ = parallax_pairs([img.measurements.point_ids[r] for r in rows], tau)
    return check_design(img.jitter, tau[pairs], what=f"image {img.name} jitter")


def observation_tau(camera, m):
    """tau (N,) of every measurement of m (ImageMeasurements) in its own band
    (factors.band_alignment.time_of)."""
    return time_of(camera, m.band, np.asarray(m.L, dtype=float))
