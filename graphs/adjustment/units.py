"""Display units and the glossary of the parameters: the one place that says in which unit
a report quotes each parameter and what each parameter means. Every human-readable output
uses it (report.md / html, analysis.md, the history table and plot, bands.md, the flags); it
lies in the lowest room of graphs (docs/architecture.md) so that the writers of every layer can.

Inside pbcal every parameter is SI (docs/conventions.md, Units); results.json keeps the SI
value and adds the display unit and factor (``display``), so that

    shown value = SI value * factor,        shown sigma = SI sigma * sigma_factor.

The unit people quote, per kind of parameter:

| kind of parameter (SI unit)                                        | shown in        |
|---|---|
| focal-plane length: interior x0, y0, df; CCD a0, b0, dx, dy; band shift_x, shift_y; across_offset (m) | µm |
|   the same on a look-angle camera (f = 1: the "length" is an angle)   | µrad         |
| CCD pixel-size change py (m)                                        | ppm of the pixel size |
| dimensionless scale: sx, sy, across_scale (-)                       | ppm             |
| distortion K1, K2, K3, P1, P2 (m^-2, m^-4, m^-6, m^-1)             | mm^-2, mm^-4, mm^-6, mm^-1 |
|   (focal-plane mm, as camera calibration reports print them; SI on a look-angle camera) |   |
| attitude angle: omega, phi, kappa, roll0, pitch0, yaw0 (rad)       | deg; sigma in arcsec |
| any other angle: boresight, CCD rotation and bending, corrections (rad) | arcsec      |
| angular rate (rad/s, rad/s2)                                        | arcsec/s, arcsec/s^2 |
| object-space position, velocity, acceleration; lever arm (m, m/s, m/s2, m/s3) | as SI  |
| time offset dt (s)                                                  | µs              |

``GLOSSARY`` gives one line per parameter: what it is and the equation it enters (the papers'
equation numbers; docs/models.md gives the equations).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, Protocol

from pbcal.factors import interior as _interior
from pbcal.factors import mounting as _mounting

from .keys import CAMERA_KINDS, ParameterId

if TYPE_CHECKING:
    from pbcal.factors.focal_plane import Camera

    from .problem import Adjustment

ARCSEC_PER_RAD = 180.0 / math.pi * 3600.0
DEG_PER_RAD = 180.0 / math.pi

FOCAL_PLANE_KINDS = ("interior", "ccd", "band", "focal_plane_correction")
ABSOLUTE_ANGLES = ("omega", "phi", "kappa", "roll0", "pitch0", "yaw0")
_DISTORTION = {"m-1": ("mm^-1", 1e-3), "m-2": ("mm^-2", 1e-6), "m-4": ("mm^-4", 1e-12), "m-6": ("mm^-6", 1e-18)}
_RATES = {"rad/s": ("arcsec/s", ARCSEC_PER_RAD), "rad/s2": ("arcsec/s^2", ARCSEC_PER_RAD)}


def display_unit(kind: str, name: str, unit: str, camera: Camera | None = None) -> dict[str, str | float]:
    """{unit, factor, sigma_unit, sigma_factor} of parameter `name` of a block of `kind` with SI
    `unit`; `camera` (focal_length, pixel_size [m]) for the focal-plane parameters."""
    def same(u: str, f: float) -> dict[str, str | float]:
        return {"unit": u, "factor": f, "sigma_unit": u, "sigma_factor": f}
    look_angle = camera is not None and camera.focal_length == 1.0
    if kind in FOCAL_PLANE_KINDS and unit == "m":
        if name == "py" and camera is not None:
            return same("ppm", 1e6 / camera.pixel_size)            # dy = -y_s py / PS: a scale along the CCD
        return same("µrad", 1e6) if look_angle else same("µm", 1e6)
    if unit == "-":
        return same("ppm", 1e6)
    if unit in _DISTORTION and not look_angle:
        return same(*_DISTORTION[unit])
    if unit == "rad":
        if name in ABSOLUTE_ANGLES and kind == "attitude":
            return {"unit": "deg", "factor": DEG_PER_RAD, "sigma_unit": "arcsec", "sigma_factor": ARCSEC_PER_RAD}
        return same("arcsec", ARCSEC_PER_RAD)
    if unit in _RATES:
        return same(*_RATES[unit])
    if unit == "s":                     # a line-time offset: fractions of a line time, microseconds
        return same("µs", 1e6)
    return same(unit or "-", 1.0)


_AXES = "XYZ"
_POSITION_POLY = {f"{c}{i}": (ax, k) for i, ax in ((1, "X"), (2, "Y"), (3, "Z")) for c, k in (("a", 1), ("b", 2))}
_VELOCITY_POLY = {f"{c}{i}": (ax, k) for i, ax in ((4, "X"), (5, "Y"), (6, "Z")) for c, k in (("a", 1), ("b", 2))}
_PRISM, _CAL = "the PRISM paper", "the calibration paper"

GLOSSARY = {
    ("interior", "x0"): f"principal point, x (along track) ({_CAL} Eq. 4, 16)",
    ("interior", "y0"): f"principal point, y (across track) ({_CAL} Eq. 5, 16)",
    ("interior", "df"): f"change of the focal length: dx = -x df / f ({_CAL} Eq. 6, 7)",
    ("interior", "K1"): f"radial distortion, r^2 term: dx = x K1 r^2 ({_CAL} Eq. 10-12)",
    ("interior", "K2"): f"radial distortion, r^4 term ({_CAL} Eq. 10-12)",
    ("interior", "K3"): f"radial distortion, r^6 term ({_CAL} Eq. 10-12)",
    ("interior", "P1"): "decentring distortion, first coefficient (Brown; docs/models.md 2.3)",
    ("interior", "P2"): "decentring distortion, second coefficient (Brown; docs/models.md 2.3)",
    ("interior", "sx"): f"optical scale along track: dx = sx x ({_CAL} Eq. 8)",
    ("interior", "sy"): f"optical scale across track: dy = sy y ({_CAL} Eq. 9)",
    ("ccd", "a0"): f"shift of the CCD along track ({_CAL} Eq. 4, 16)",
    ("ccd", "b0"): f"shift of the CCD across track, along the line of detectors ({_CAL} Eq. 5, 16)",
    ("ccd", "py"): f"change of the pixel size: dy = -y_s py / PS, a scale along the CCD ({_CAL} Eq. 13)",
    ("ccd", "theta"): f"rotation of the CCD in the focal plane ({_CAL} Eq. 14, 15)",
    ("ccd", "delta"): f"bending of the CCD: angle between its end tangents ({_CAL} Eq. 17-19)",
    ("ccd", "dx"): f"offset of the CCD centre from the principal point, x ({_CAL} Eq. 3)",
    ("ccd", "dy"): f"offset of the CCD centre from the principal point, y ({_CAL} Eq. 3)",
    ("mounting", "bX"): f"boresight misalignment, rotation about the platform x axis ({_CAL} Eq. 23)",
    ("mounting", "bY"): f"boresight misalignment, rotation about the platform y axis ({_CAL} Eq. 23)",
    ("mounting", "bZ"): f"boresight misalignment, rotation about the platform z axis ({_CAL} Eq. 23)",
    **{("mounting", f"d{a}"): f"lever arm from the platform origin to the perspective centre, {a} "
       f"({_CAL} Eq. 28)" for a in _AXES},
    **{("trajectory", f"{a}0"): f"sensor position {a} at the first line (tau = 0), object frame of the model "
       f"({_PRISM} Eq. 16-19; {_CAL} Eq. 29)" for a in _AXES},
    **{("trajectory", f"u{a.lower()}"): f"sensor velocity {a} at the first line, Kepler / J2 motion "
       f"({_PRISM} Eq. 18, 19, 21)" for a in _AXES},
    **{("trajectory", n): f"position polynomial, {'linear' if k == 1 else 'quadratic'} term of {a}(tau) "
       f"({_PRISM} Eq. 16, 17; {_CAL} Eq. 29)" for n, (a, k) in _POSITION_POLY.items()},
    **{("trajectory", f"V{a}0"): f"velocity {a} at the first line ({_CAL} Eq. 29)" for a in _AXES},
    **{("trajectory", n): f"velocity polynomial, {'linear' if k == 1 else 'quadratic'} term of V{a}(tau) "
       f"({_CAL} Eq. 29)" for n, (a, k) in _VELOCITY_POLY.items()},
    **{("orbit", f"{a}0"): f"ECEF position {a} of the orbit arc at its epoch (propagated orbit; "
       "docs/models.md 5)" for a in _AXES},
    **{("orbit", f"V{a}0"): f"ECEF velocity {a} of the orbit arc at its epoch (docs/models.md 5)" for a in _AXES},
    ("attitude", "omega"): f"exterior orientation angle omega, rotation about X ({_PRISM} Eq. 19, 20)",
    ("attitude", "phi"): f"exterior orientation angle phi, rotation about Y ({_PRISM} Eq. 19, 20)",
    ("attitude", "kappa"): f"exterior orientation angle kappa at the first line, rotation about Z "
                           f"({_PRISM} Eq. 19, 20)",
    ("attitude", "d1"): f"kappa rate: kappa = kappa0 + d1 tau ({_PRISM} Eq. 20, 23)",
    ("attitude", "d2"): f"kappa quadratic term: kappa = kappa0 + d1 tau + d2 tau^2 ({_PRISM} Eq. 20, 23)",
    ("attitude", "a4"): f"kappa rate of the ON/P models (the K models' d1) ({_PRISM} Eq. 17, 23)",
    ("attitude", "b4"): f"kappa quadratic term of the ON/P models (the K models' d2) ({_PRISM} Eq. 17, 23)",
    **{("attitude", f"{a}{k}"): f"platform {a} {('at the first line', 'rate', 'quadratic term')[k]} "
       f"(rotation about the orbital {ax} axis; {_CAL} Eq. 24, 29)"
       for a, ax in (("roll", "x"), ("pitch", "y"), ("yaw", "z")) for k in range(3)},
    **{("attitude_correction", a): f"{a} bias of the vendor attitude, about the camera axes (docs/models.md 6.2)"
       for a in ("roll", "pitch", "yaw")},
    **{("attitude_correction", f"{a}_rate"): f"{a} drift of the vendor attitude (docs/models.md 6.2)"
       for a in ("roll", "pitch", "yaw")},
    ("time_offset", "dt"): "offset of the line times from the vendor's (docs/models.md 6.2)",
    ("focal_plane_correction", "across_scale"): "scale of the across-track focal-plane coordinate "
                                                 "(docs/models.md 6.2)",
    ("focal_plane_correction", "across_offset"): "offset of the across-track focal-plane coordinate "
                                                  "(docs/models.md 6.2)",
}


def sigma_text(x: float) -> str:
    """A sigma to three significant digits, whole units from 1000 on."""
    return f"{x:.0f}" if abs(x) >= 1000 else f"{x:.3g}"


def value_text(x: float, sigma: float | None = None) -> str:
    """`x` to the precision its sigma supports (two significant digits of the sigma), else 6 digits;
    a value that rounds to zero is "0", not "-0"."""
    if sigma is None or not sigma > 0 or not math.isfinite(sigma):
        text = f"{x:.6g}"
    elif max(abs(x), sigma) < 1e-3:                      # scientific, to the sigma's second digit
        top = math.floor(math.log10(max(abs(x), sigma)))
        text = f"{x:.{min(top - math.floor(math.log10(sigma)) + 1, 12)}e}"
    else:
        text = f"{x:.{min(max(1 - math.floor(math.log10(sigma)), 0), 12)}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text


def shown(e: Mapping[str, Any]) -> tuple[str, str, str]:
    """(estimate, sigma, scaled sigma) of a results estimate as text with their display units."""
    d = e["display"]
    s = None if e["sigma"] is None else e["sigma"] * d["sigma_factor"]
    ss = None if e["sigma_scaled"] is None else e["sigma_scaled"] * d["sigma_factor"]
    ref = s * d["factor"] / d["sigma_factor"] if s is not None else None
    return (f"{value_text(e['value'] * d['factor'], ref)} {d['unit']}",
            "" if s is None else f"{sigma_text(s)} {d['sigma_unit']}",
            "" if ss is None else f"{sigma_text(ss)} {d['sigma_unit']}")


class Estimates(Protocol):
    """What display_estimates reads of a result (result.AdjustmentResult, which imports this module)."""

    def sigmas(self, scaled: bool = False) -> dict[str, float]: ...

    def parameters(self) -> dict[str, ParameterId]: ...

    def estimates(self) -> dict[str, tuple[float, str]]: ...


def display_estimates(result: Estimates,
                      cameras: Callable[[str, str], Camera | None]) -> dict[str, dict[str, Any]]:
    """{label: {value, mode, unit, sigma, sigma_scaled, display, meaning}} of every parameter of
    an adjustment result (Estimates: graphs.adjustment.result.AdjustmentResult): SI values and sigmas (None where not
    estimated or not finite) with their display units (for ``shown``) and glossary line.
    `cameras(kind, owner)`: the camera of a block; each entry also holds the parameter's
    identity (keys.BlockId.identity: kind, owner, ccd, band)."""
    sig, sig_s, ids = result.sigmas(), result.sigmas(scaled=True), result.parameters()

    def finite(x: float | None) -> float | None:
        return None if x is None or not math.isfinite(x) else float(x)
    out = {}
    for k, (v, m) in result.estimates().items():
        p = ids[k]
        kind = p.block.kind
        out[k] = {"value": v, "mode": m, "unit": p.unit, "sigma": finite(sig.get(k)),
                  "sigma_scaled": finite(sig_s.get(k)),
                  "display": display_unit(kind, p.name, p.unit, cameras(kind, p.block.owner)),
                  "meaning": glossary(kind, p.name), **p.block.identity()}
    return out


def cameras_of(adj: Adjustment) -> Callable[[str, str], Camera | None]:
    """cameras(kind, owner) for display_unit and display_estimates: a camera block's owner is a
    camera, an image block's an image (an orbit arc has no camera)."""
    cams = {c.name: c.camera for c in adj.cameras}
    of_image = {img.name: cams[img.camera] for img in adj.images}

    def camera(kind: str, owner: str) -> Camera | None:
        return (cams if kind in CAMERA_KINDS else of_image).get(owner)
    return camera


def glossary(kind: str, name: str) -> str:
    """The glossary line of parameter `name` of a block of `kind`, or '' outside the glossary."""
    return GLOSSARY.get((kind, name), "")


_CAMERA_UNITS = {"interior": dict(zip(_interior.NAMES, _interior.UNITS)),
                 "ccd": dict(zip(_interior.CCD_NAMES, _interior.CCD_UNITS)),
                 "mounting": dict(zip(_mounting.NAMES, _mounting.UNITS))}


def camera_parameter_display(kind: str, name: str) -> dict[str, str | float]:
    """display_unit of parameter `name` of a camera block of `kind` known from the calibration
    history alone (it stores identities, not units); without the camera, py is shown in µm."""
    unit = _CAMERA_UNITS.get(kind, {}).get(name, "")
    return display_unit(kind, name, unit)
