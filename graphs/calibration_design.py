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
"""

from pbcal.factors.parameters import FIXED, FREE

from .estimability import SingularDesignError


def _mode(block, name):
    return block.modes[block.names.index(name)]


def _used(block, name):
    return _mode(block, name) != FIXED


def check_calibration_design(interior, ccds):
    """Apply the rules; raise SingularDesignError for a singular configuration, return the
    list of flags (strings) of weak ones."""
    flags = []
    shape = ("a0", "b0", "py", "theta")
    if any(_used(b, n) for b in ccds for n in shape):
        if not any(all(not _used(b, n) for n in shape) for b in ccds):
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
