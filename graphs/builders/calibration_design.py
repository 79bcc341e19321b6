"""Datum and estimability rules of a calibration run (the calibration paper (Rodrigues,
"Aspectos teóricos da calibração geométrica em órbita de sensores remotos imageadores lineares
do tipo pushbroom") sections 4 and 7), checked
before solving. A configuration the rules call singular is refused with the reason
(SingularDesignError); one they call weak is solved and flagged.

Rules (free = estimated without prior; "used" = free or weighted):
1. Datum: when any CCD has a0, b0, py or theta used, one CCD (the datum CCD) must have all
   four fixed -- it fixes the reference of the focal plane (Poli 2005, Weser et al. 2008).
2. df free with sx or sy used: the same scale twice; fix sx, sy when df is used (refuse).
   With df weighted (a refined f) sy may be estimated (allowed).
3. x0 (y0) free with a0 (b0) free on some CCD: the CCD shifts absorb the principal point;
   fix x0, y0 (or weight them) when a0, b0 are used (refuse).
4. dx_i (dy_i) used together with a0_i (b0_i) used on the same CCD: the two options of the
   paper are exclusive -- dx, dy fixed with a0, b0 free, or dx, dy weighted without a0, b0 (refuse).
5. sy used with py free on some CCD: highly correlated (flag).
6. P1 or P2 used: decentring is estimable only with images rotated by 90 deg about the
   optical axis, which a pushbroom camera does not provide from a single view direction (flag).

Band alignment (ABE, factors.band_alignment) of a multi-band camera, `check_band_design`:
7. The reference band's alignment block must stay fixed: it is the datum of the band
   alignment. A shift of every band including the reference is a boresight change (bX, bY)
   and a rotation of every band a yaw (bZ), so with the reference fixed the band shifts and
   rotations are relative and separable from the mounting and the per-CCD shifts of the
   reference band (refuse otherwise). Likewise a band scale is relative to the reference
   band's scale, which df carries: df and the band scales are separable.
8. shift_x (along track) of a band is seen only through the band's along-track parallax:
   the band sees a point at a different time, from a position displaced by the base B = v
   (time separation), and a common height change dh of the points it measures moves them in
   the band by B / H dh along track (B / H = |dx_b| / f, e.g. 1.5e-3). With neither a
   surveyed point (GCP) measured in the band nor a point of the band measured in a second
   image (which fixes the heights), shift_x is not separable from the heights of the band's
   tie points (refuse); shift_y, rotation and scale are.
9. shift_x of a band is indistinguishable from an error of the band's line delay (a time
   shift of its lines): the delay is taken as known and shift_x absorbs its error (noted
   whenever shift_x is estimated).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

import gtsam
import numpy as np

from pbcal.factors.band_alignment import BAND, BAND_NAMES
from pbcal.factors.interior import CCD
from pbcal.factors.parameters import FIXED, FREE

from ..adjustment.estimability import SingularDesignError
from ..adjustment.keys import BANDS_PER_CAMERA, BlockId, parameter_label

if TYPE_CHECKING:
    from pbcal.factors.focal_plane import Camera
    from pbcal.factors.parameters import ParameterBlock

    from ..adjustment.ground import ImageMeasurements


DATUM_CCD = ("a0", "b0", "py", "theta")     # rule 1: the parameters the datum CCD keeps fixed


def datum_parameters(blocks: Iterable[tuple[BlockId, ParameterBlock]]) -> dict[str, str]:
    """{parameter label: why it is the datum} of the fixed parameters of `blocks` (every block of
    an adjustment with its BlockId) that define the datum of the camera model: rule 1's datum
    CCD (a0, b0, py, theta of a CCD that has the four fixed while another CCD of its camera
    estimates one of them) and rule 7's reference band (the alignment of band 0 of a camera while
    another band's is estimated). The other fixed parameters are fixed by the job (its file or
    the sensor's defaults), not by a datum rule."""
    groups: dict[tuple[str, str], list[tuple[BlockId, ParameterBlock]]] = {}
    for bid, block in blocks:
        if bid.kind in (CCD, BAND):
            groups.setdefault((bid.kind, bid.owner), []).append((bid, block))
    out: dict[str, str] = {}
    for (kind, camera), group in groups.items():
        names = DATUM_CCD if kind == CCD else BAND_NAMES
        if not any(_used(b, n) for _, b in group for n in names):
            continue
        for bid, b in group:
            if kind == CCD and not any(_used(b, n) for n in names):
                why = (f"datum CCD {bid.ccd} of camera {camera}: it fixes the reference of the focal plane "
                       f"(the calibration paper section 7)")
            elif kind == BAND and gtsam.Symbol(bid.key).index() % BANDS_PER_CAMERA == 0:
                why = (f"reference band {bid.band} of camera {camera}: the datum of the band alignment "
                       f"(the other bands' alignment is relative to it)")
            else:
                continue
            out.update({parameter_label(bid.label, n): why for n in names})
    return out


def _mode(block: ParameterBlock, name: str) -> str:
    return block.modes[block.names.index(name)]


def _used(block: ParameterBlock, name: str) -> bool:
    return _mode(block, name) != FIXED


def check_calibration_design(interior: ParameterBlock, ccds: Sequence[ParameterBlock]) -> list[str]:
    """Apply the rules; raise SingularDesignError for a singular configuration, return the
    list of flags (strings) of weak ones."""
    flags: list[str] = []
    if any(_used(b, n) for b in ccds for n in DATUM_CCD):
        if not any(all(not _used(b, n) for n in DATUM_CCD) for b in ccds):
            raise SingularDesignError("no datum CCD: fix a0, b0, py and theta of one CCD (the calibration paper section 7: "
                                      "one CCD must stay fixed to define the focal-plane reference)")
    if _mode(interior, "df") == FREE:
        both = [n for n in ("sx", "sy") if _used(interior, n)]
        if both:
            raise SingularDesignError(f"df is free together with {', '.join(both)}: they model the same scale "
                                      f"(the calibration paper section 7); fix sx and sy, or weight df (a refined f)")
    for p, s in (("x0", "a0"), ("y0", "b0")):
        if _mode(interior, p) == FREE:
            on = [i for i, b in enumerate(ccds) if _mode(b, s) == FREE]
            if on:
                raise SingularDesignError(f"{p} is free together with {s} of CCD(s) {on}: the CCD shifts absorb "
                                          f"the principal point (the calibration paper section 4.2); fix or weight {p}")
    for i, b in enumerate(ccds):
        for off, shift in (("dx", "a0"), ("dy", "b0")):
            if _used(b, off) and _used(b, shift):
                raise SingularDesignError(f"CCD {i}: {off} and {shift} are both estimated; use either {shift} with "
                                          f"{off} fixed or {off} weighted without {shift} (the calibration paper section 7)")
    if _used(interior, "sy") and any(_mode(b, "py") == FREE for b in ccds):
        flags.append("sy is estimated with free per-CCD py: highly correlated (the calibration paper section 7)")
    dec = [n for n in ("P1", "P2") if _used(interior, n)]
    if dec:
        flags.append(f"{', '.join(dec)} estimated: decentring is not estimable from a single view direction "
                     f"without images rotated 90 deg about the optical axis (the calibration paper section 4.1)")
    return flags


def check_band_design(camera: Camera, bands: Sequence[ParameterBlock] | None, images: Sequence[ImageMeasurements],
                      gcp_ids: Sequence[str]) -> list[str]:
    """Rules 7-9 for a camera's band-alignment blocks `bands` (one per band) with the
    measurements (ground.ImageMeasurements) of its `images`; SingularDesignError for a
    singular configuration, else the list of remarks (strings)."""
    if not camera.bands or not bands:
        return []
    names = camera.band_names
    used_ref = [n for n in BAND_NAMES if _used(bands[0], n)]
    if used_ref:
        raise SingularDesignError(f"band alignment of the reference band {names[0]} estimated ({', '.join(used_ref)}): "
                                  f"it is the datum of the band alignment (a shift of every band is a boresight "
                                  f"change); fix it")
    gcps = set(gcp_ids)
    images_of: dict[tuple[int, str], set[int]] = {}   # (band, point) -> images measuring it
    for k, m in enumerate(images):
        band = np.zeros(len(m.point_ids), dtype=int) if m.band is None else np.asarray(m.band, dtype=int)
        for b, p in zip(band.tolist(), m.point_ids):
            images_of.setdefault((b, p), set()).add(k)
    flags: list[str] = []
    for b in range(1, len(names)):
        if not _used(bands[b], "shift_x"):
            continue
        points = [p for (bb, p) in images_of if bb == b]
        controlled = any(p in gcps for p in points) or any(len(images_of[(b, p)]) > 1 for p in points if p not in gcps)
        if not controlled:
            raise SingularDesignError(
                f"band {names[b]}: shift_x is estimated but no GCP is measured in the band and none of its tie points "
                f"is measured in a second image: the along-track shift equals a common height change of its tie "
                f"points times the band's base-to-height ratio |dx_b| / f (the along-track parallax); measure GCPs "
                f"in the band, use a second pass, or fix shift_x")
        flags.append(f"band {names[b]}: shift_x also absorbs any error of the band's line delay (a time shift of "
                     f"its lines is an along-track shift)")
    return flags
