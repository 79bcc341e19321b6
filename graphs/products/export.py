"""``pbcal export``: the solved model of an image as an RPC00B model (RPB text and DIMAP XML).

    pbcal export RESULT_DIR --image ID --rpc PREFIX [--heights MIN MAX] [--force] [-q]

writes ``PREFIX.RPB`` (DigitalGlobe / GDAL RPB text, ground-to-image model, 0-based pixel
centres) and ``PREFIX.XML`` (DIMAP v1 Geoposition/Rational_Sensor_Model/Global_RFM with the
ground-to-image *and* image-to-ground models, 1-based pixel centres), and prints the fit
error of the RPC against the solved rigorous model.

Model: ``graphs.products.solved.solved_image`` reloads the job of the result folder (its hash
checked), sets every block to the run's estimates and gives the image's ImageModel and
state; ``scenarios.rpc_fit.fit_rpc`` fits the RPC00B ratios of cubics

    col_n = P_c(lon_n, lat_n, h_n) / Q_c(...),   row_n = P_r(...) / Q_r(...),
    v_n = (v - OFF) / SCALE,

terrain-independently on a 3-D grid (21 x 21 image points x 7 heights) of the rigorous
image-to-ground, in the image's own pixel convention (vendor (col, row) = pbcal (C, L) +
pixel_origin: 1 for a DIMAP product, 0 for ISD or a simulated sensor). The writers shift
the image offsets to each format's convention.

Heights: the RPC serves ellipsoidal heights h in [MIN, MAX]; ``--heights`` gives them, else
they are the range [h_lo, h_hi] of the job's surveyed ground points observed in the image
(ellipsoidal heights of their ECEF coordinates) widened by a margin on both sides,

    margin = max(HEIGHT_MARGIN_M, HEIGHT_MARGIN_FRACTION * (h_hi - h_lo)).

Fit error (``scenarios.rpc_fit.rpc_fit_error``): on a check grid of cell centres (20 x 20 image
points at 6 heights, none on the fit's levels) the RPC ground-to-image of the rigorous
model's ground points minus their pixels, and the rigorous ground-to-image of the RPC's
image-to-ground minus the pixels; max |dC|, |dL| and RMS over both components, in pixels.

Outputs: both texts are formed before anything is written; each file is written
atomically (``scenarios.atomic.atomic_write_text``: a temporary file in the same folder
renamed over the target); if the second write fails, a first file this export created is
removed again (one it replaced under --force stays replaced). An existing PREFIX.RPB or PREFIX.XML is refused unless
``--force``, and replaced then only as the pair of an earlier pbcal export: a regular file, with a
PREFIX.XML of pbcal's DIMAP profile (scenarios.rpc.DIMAP_PROFILE; a vendor's RPB or XML is never
replaced); PREFIX's folder must exist.
Never, even with ``--force``: a file the solved model was read from (the job file and every
file it reads, found from the result folder given: see graphs.products.solved), checked
first so that no hint to use --force points at an input.
Every refusal is a ValueError naming the path (exit code 2) and nothing is written.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pbcal.factors.frames import ecef_to_geodetic
from pbcal.scenarios.atomic import atomic_write_text
from pbcal.scenarios.rpc import DIMAP_PROFILE, RPC, format_dimap_rfm, format_rpb
from pbcal.scenarios.rpc_fit import RPCFitError, fit_rpc, rpc_fit_error

from .locate import HEIGHT_RANGE
from .solved import SolvedImage, solved_image
from ..output.result_folder import read_results

HEIGHT_MARGIN_M = 200.0             # least widening of the ground points' height range [m]
HEIGHT_MARGIN_FRACTION = 0.25       # ... or this fraction of the range, if larger
MIN_HEIGHT_SPAN_M = 1.0             # an RPC needs a height range of at least this [m]
SUFFIXES = (".RPB", ".XML")


@dataclass
class Export:
    """What ``export_rpc`` wrote: the files, the RPC, its height range and how it was
    chosen, and its fit error (scenarios.rpc_fit.RPCFitError, pixels)."""

    image: str
    paths: tuple[str, ...]
    rpc: RPC
    height_range: tuple[float, float]
    height_source: str
    error: RPCFitError
    check_heights: tuple[float, ...]
    pixel_origin: float


def output_paths(prefix: str | os.PathLike[str], force: bool = False, inputs: Sequence[str] = ()) -> tuple[str, ...]:
    """(PREFIX.RPB, PREFIX.XML), checked: PREFIX names a file in an existing folder, neither
    output is one of the `inputs` (the files the solved model was read from, compared as real
    paths; refused even with `force`) and neither exists (with `force`: exists only as a
    regular file)."""
    prefix = os.fspath(prefix)
    if not prefix or prefix.endswith(os.sep) or os.path.basename(prefix) in ("", ".", ".."):
        raise ValueError(f"--rpc {prefix!r}: must be a path prefix ending in a file name (writes PREFIX.RPB, "
                         f"PREFIX.XML)")
    stem, ext = os.path.splitext(prefix)
    if ext.upper() in SUFFIXES:
        prefix = stem                               # --rpc out/P.RPB means the prefix out/P
    folder = os.path.dirname(os.path.abspath(prefix))
    if not os.path.isdir(folder):
        raise ValueError(f"--rpc {prefix}: the folder {folder} does not exist")
    paths = tuple(prefix + s for s in SUFFIXES)
    read = {os.path.realpath(f) for f in inputs}
    for p in paths:
        if os.path.realpath(p) in read:
            raise ValueError(f"{p}: the solved model was read from this file (an input of the run's job); pbcal never "
                             f"replaces it: choose another --rpc PREFIX")
        if os.path.islink(p) or (os.path.lexists(p) and not os.path.isfile(p)):
            raise ValueError(f"{p}: exists and is not a regular file; pbcal will not replace it")
        if os.path.exists(p) and not force:
            raise ValueError(f"{p}: exists; pass --force to replace it")
    ours = _is_export(paths[1])
    for p in paths:
        if os.path.exists(p) and not ours:
            raise ValueError(f"{p}: exists and is not part of an RPC that pbcal export wrote ({paths[1]} is not a DIMAP "
                             f"file of profile {DIMAP_PROFILE}); pbcal will not replace it")
    return paths


def _is_export(xml: str) -> bool:
    """`xml` is the DIMAP file of an earlier pbcal export (its METADATA_PROFILE is pbcal's): the
    pair PREFIX.RPB / PREFIX.XML is then pbcal's to replace (an RPB alone cannot tell)."""
    try:
        with open(xml, "rb") as f:
            head = f.read(512)
    except OSError:
        return False
    return f"<METADATA_PROFILE>{DIMAP_PROFILE}</METADATA_PROFILE>".encode() in head


def check_heights(heights: Sequence[float]) -> tuple[float, float]:
    """(h_min, h_max) [m] of --heights, checked: finite, increasing by >= MIN_HEIGHT_SPAN_M,
    within locate.HEIGHT_RANGE."""
    h0, h1 = (float(v) for v in heights)
    if not (np.isfinite(h0) and np.isfinite(h1)):
        raise ValueError(f"--heights: MIN and MAX must be finite, got {h0:g} {h1:g}")
    if h1 - h0 < MIN_HEIGHT_SPAN_M:
        raise ValueError(f"--heights: MAX must exceed MIN by at least {MIN_HEIGHT_SPAN_M:g} m, got {h0:g} {h1:g}")
    if h0 < HEIGHT_RANGE[0] or h1 > HEIGHT_RANGE[1]:
        raise ValueError(f"--heights {h0:g} {h1:g}: outside the physical range {HEIGHT_RANGE[0]:g} .. "
                         f"{HEIGHT_RANGE[1]:g} m of ellipsoidal heights")
    return h0, h1


def ground_height_range(solved: SolvedImage) -> tuple[float, float, str]:
    """(h_min, h_max, description) from the ellipsoidal heights of the job's surveyed ground
    points observed in the image, widened by max(HEIGHT_MARGIN_M, HEIGHT_MARGIN_FRACTION *
    span) on both sides (see the module docstring)."""
    X = None if solved.ground_ecef is None else np.asarray(solved.ground_ecef, dtype=float).reshape(-1, 3)
    if X is None or X.shape[0] == 0:
        raise ValueError(f"{solved.result_dir}: the job has no surveyed ground points to take the heights from; "
                         f"give --heights MIN MAX")
    _, _, h = ecef_to_geodetic(X)
    h = np.asarray(h, dtype=float)
    h = h[np.isfinite(h)]
    if h.size == 0:
        raise ValueError(f"{solved.result_dir}: the job's ground points have no finite heights; give --heights")
    lo, hi = float(h.min()), float(h.max())
    margin = max(HEIGHT_MARGIN_M, HEIGHT_MARGIN_FRACTION * (hi - lo))
    h0, h1 = max(lo - margin, HEIGHT_RANGE[0]), min(hi + margin, HEIGHT_RANGE[1])
    return h0, h1, (f"{h.size} ground point(s) observed in the image, heights {lo:.1f} .. {hi:.1f} m, "
                    f"widened by {margin:.0f} m")


def _sat_id(text: object) -> str:
    """An RPB satId: the sensor name without quotes, semicolons or spaces."""
    return re.sub(r"[^A-Za-z0-9_.+-]", "_", str(text or "XXX"))[:40] or "XXX"


def export_rpc(result_dir: str, image_id: str, prefix: str | os.PathLike[str], heights: Sequence[float] | None = None,
               force: bool = False) -> Export:
    """Fit the RPC00B of image `image_id` of the result folder and write PREFIX.RPB and
    PREFIX.XML; returns an Export. `heights`: (h_min, h_max) [m] or None (from the ground
    points, see ground_height_range)."""
    hr = check_heights(heights) if heights is not None else None
    if not os.path.isdir(result_dir):
        raise ValueError(f"{result_dir}: no such result folder")
    doc = read_results(result_dir)
    solved = solved_image(result_dir, image_id)
    output_paths(prefix, force, solved.inputs or ())     # refusals before the fit
    if hr is not None:
        source = "--heights"
    else:
        h0, h1, source = ground_height_range(solved)
        hr = (h0, h1)
    name = f"{os.path.basename(os.path.abspath(result_dir))} image {image_id}"
    try:
        with np.errstate(all="ignore"):
            rpc = fit_rpc(solved.model, solved.state, hr, pixel_origin=solved.pixel_origin,
                          source=f"RPC of {name}")
            err = rpc_fit_error(rpc, solved.model, solved.state, hr)
    except (RuntimeError, ArithmeticError, np.linalg.LinAlgError) as exc:
        raise ValueError(f"{result_dir}: image {image_id}: the RPC fit failed ({exc})") from None
    if not all(np.isfinite(v) for v in (err.inverse_max, err.direct_max, err.inverse_rms, err.direct_rms)):
        raise ValueError(f"{result_dir}: image {image_id}: the RPC fit has non-finite errors over heights "
                         f"{hr[0]:g} .. {hr[1]:g} m (rays that miss the ellipsoid?); give other --heights")
    texts = (format_rpb(rpc, sat_id=_sat_id(doc["run"].get("sensor")), band_id="P"), format_dimap_rfm(rpc))
    paths = output_paths(prefix, force, solved.inputs or ())     # again, just before writing
    new = [not os.path.exists(p) for p in paths]
    written = []
    try:
        for path, text in zip(paths, texts):
            atomic_write_text(path, text, create_folder=False)
            written.append(path)
    except BaseException:
        for path, was_new in zip(written, new):   # no half export: a file this call created goes again
            if was_new:
                with contextlib.suppress(OSError):
                    os.remove(path)
        raise
    n_h = 6                                        # rpc_fit_error's default check grid heights
    checks = tuple(hr[0] + (np.arange(n_h) + 0.5) * (hr[1] - hr[0]) / n_h)
    return Export(image_id, paths, rpc, hr, source, err, checks, float(solved.pixel_origin))


def summary(ex: Export) -> str:
    """The lines ``pbcal export`` prints."""
    e = ex.error
    conv = "1-based" if ex.pixel_origin == 1 else "0-based" if ex.pixel_origin == 0 else f"origin {ex.pixel_origin:g}"
    return "\n".join([
        f"image {ex.image}: RPC00B written to {ex.paths[0]} (0-based pixel centres) and {ex.paths[1]} "
        f"(DIMAP Global_RFM, 1-based); the image's own pixels are {conv}",
        f"heights {ex.height_range[0]:.1f} .. {ex.height_range[1]:.1f} m (ellipsoidal; {ex.height_source})",
        f"fit error over a check grid of {e.n_points} points at heights "
        f"{', '.join(f'{h:.1f}' for h in ex.check_heights)} m:",
        f"  ground-to-image (RPB, XML Inverse_Model): max {e.inverse_max:.2e} px, RMS {e.inverse_rms:.2e} px",
        f"  image-to-ground (XML Direct_Model):       max {e.direct_max:.2e} px, RMS {e.direct_rms:.2e} px"])
