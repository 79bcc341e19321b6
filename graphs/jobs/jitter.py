"""The ``[images.jitter]`` table of a job file: a high-frequency attitude correction
(factors.jitter) composed onto an image's platform, whatever its source (strip jobs) or
its orbit-attitude model (calibration jobs).

    [images.jitter]
    knot_spacing_s = 0.031          # cubic B-spline knots: at most 1 / (2 corner_hz), above dt / 2
    psd_rad2_per_hz = 1.8e-11       # S_0 of the stated PSD S(f) = S_0 / (1 + (f / f_c)^2), per axis
    corner_hz = 8.0                 # f_c, the upper edge of the jitter band to resolve
    axes = ["roll", "pitch"]        # estimated axes (default roll and pitch; yaw fixed at 0)

The knots cover the span of the image's parallax pairs (a point measured twice in the
image: staggered-CCD overlaps or bands); the design check (factors.jitter.check_design)
runs when the job is assembled and its refusal names the problem. The knot priors' sigmas
(stationary, and between neighbouring knots) must lie in the sanity range of any prior
sigma (graphs.adjustment.sanity.SIGMA_BOUNDS): outside it a value is a typo, and its weights overflow.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import TYPE_CHECKING, Any, TypeVar

from pbcal.factors.jitter import AttitudeSpline, GaussMarkovPSD, JitterSeries, axes_problem, parallax_pairs

from ..adjustment.jitter_graph import observation_tau
from ..adjustment.sanity import SIGMA_BOUNDS
from .schema import TABLES

if TYPE_CHECKING:
    from pbcal.factors.focal_plane import Camera

    from ..adjustment.problem import ImageBlocks
    from ..builders.calibration import OAImage
    from .schema import Doc

Image = TypeVar("Image", "ImageBlocks", "OAImage")

DEFAULT_AXES = ("roll", "pitch")


def jitter_of(doc: Doc, im: Mapping[str, Any], w: str, img: Image, camera: Camera) -> Image:
    """`img` (graphs.adjustment.problem.ImageBlocks or graphs.builders.calibration.OAImage: a dataclass with
    name, measurements and jitter) with the jitter series of its [images.jitter] table, if
    any."""
    if "jitter" not in im:
        return img
    ww = f"{w}.jitter"
    j = doc.table(im["jitter"], ww, TABLES["[images.jitter]"])
    spacing = doc.positive(j, "knot_spacing_s", ww)
    psd = GaussMarkovPSD(doc.positive(j, "psd_rad2_per_hz", ww), doc.positive(j, "corner_hz", ww))
    axes = doc.get(j, "axes", ww, list, required=False, default=list(DEFAULT_AXES))
    problem = axes_problem(axes)
    if problem:
        raise doc.err(f"{ww}.axes", problem)
    m = img.measurements
    tau = observation_tau(camera, m)
    rows, _ = parallax_pairs(m.point_ids, tau)
    if rows.size == 0:
        raise doc.err(ww, f"image {img.name} has no parallax pair (a point measured twice in it, on staggered "
                      f"CCDs or in two bands): its jitter is not observable")
    tau = tau[rows]
    try:
        spline = AttitudeSpline.covering(float(tau.min()), float(tau.max()), spacing)
    except ValueError as exc:
        raise doc.err(f"{ww}.knot_spacing_s", str(exc)) from None
    _, sigma_w = psd.ar1(spline.spacing)
    for s, what in ((psd.sigma, f"psd_rad2_per_hz = {psd.level:g} with corner_hz = {psd.corner_hz:g} give a "
                                "stationary sigma sqrt(pi S_0 f_c / 2)"),
                    (sigma_w, f"corner_hz = {psd.corner_hz:g} with knots every {spline.spacing:g} s "
                              "(knot_spacing_s) give a sigma between neighbouring knots")):
        if not SIGMA_BOUNDS[0] <= s <= SIGMA_BOUNDS[1]:
            raise doc.err(ww, f"{what} of {s:g} rad, outside the sanity range [{SIGMA_BOUNDS[0]:g}, "
                          f"{SIGMA_BOUNDS[1]:g}] of a prior sigma")
    return replace(img, jitter=JitterSeries(spline, spline.blocks(tuple(axes)), psd))
