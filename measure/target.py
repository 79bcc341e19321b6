"""One entry point for every method: `measure_chip` checks the chip and the target against
each other and calls the method (default per target kind: ellipse for circles, lines for
crosses and L targets; centroid on request for circles and crosses, whose centroid is their
point; an L's centroid is not).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from . import centroid, ellipse, lines
from .common import Measurement

TARGETS = ("circle", "cross", "L")
METHODS: dict[str, Callable[..., Measurement]] = {"centroid": centroid.measure, "ellipse": ellipse.measure, "lines": lines.measure}
DEFAULT_METHOD = {"circle": "ellipse", "cross": "lines", "L": "lines"}
APPROX_PX = 2              # how far an approximate position may lie from the target
ALLOWED = {"circle": ("centroid", "ellipse"), "cross": ("centroid", "lines"), "L": ("lines",)}


def min_chip_side(target: str, size_px: float, width_px: float | None = None) -> int:
    """Smallest chip side [px] that shows the whole target, its blur and a background ring
    (2 px) on every side, with the approximate position up to APPROX_PX from the target."""
    if target == "L":
        half = lines.reach(target, size_px) + (width_px or 0) / 2 + 3
    else:
        half = centroid.half_window(size_px)
    return int(2 * (np.ceil(half) + 2 + APPROX_PX) + 1)


def check_method(target: str, method: str | None) -> str:
    """The method to use for `target` (`method` None: the default); ValueError if it does not apply."""
    if target not in TARGETS:
        raise ValueError(f"unknown target kind {target!r}; kinds: {', '.join(TARGETS)}")
    method = method or DEFAULT_METHOD[target]
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; methods: {', '.join(METHODS)}")
    if method not in ALLOWED[target]:
        raise ValueError(f"method {method} does not measure {target} targets (use {' or '.join(ALLOWED[target])})")
    return method


def measure_chip(chip: npt.ArrayLike, approx: tuple[float, float], target: str, size_px: float,
                 width_px: float | None = None, method: str | None = None,
                 saturation: float | None = None) -> Measurement:
    """Measurement of the `target` near `approx` (chip column, line) on a 2-D float chip."""
    method = check_method(target, method)
    return METHODS[method](np.asarray(chip, dtype=float), approx, size_px=size_px, width_px=width_px,
                           saturation=saturation, target=target)
