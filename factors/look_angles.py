"""Interior orientation given as look angles per image column (vendor "perfect sensor" or
per-detector line-of-sight tables), plugged into ImageModel(interior=...) with f = 1.

The camera frame is pbcal's (ray along (x_c, y_c, -f)), x_c along track, y_c across track.
For column C (pbcal convention: 0-based, integers at pixel centres) the interior gives

    x_c = g(a(C)),   y_c = g(b(C)),   f = 1,

with a, b the along- and across-track look-angle functions of the column and g the
identity (the vendor gives direction components) or tan (the vendor gives angles). The
reader supplies a, b in pbcal's column convention and the camera -> vendor-frame rotation
(in the platform), so sign and axis conventions live in one place per product.

No parameters: ``blocks`` is empty and ``correct`` returns no Jacobians.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np
import numpy.typing as npt

# a look-angle function of the column: C -> (value, d value / dC)
ColumnFunction = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


class PolynomialOfColumn:
    """p(C) = sum_k c_k ((C - offset) / scale)^k, and dp/dC."""

    def __init__(self, coefficients: npt.ArrayLike, offset: float = 0.0, scale: float = 1.0) -> None:
        self.coefficients = np.atleast_1d(np.asarray(coefficients, dtype=float))
        if self.coefficients.ndim != 1 or self.coefficients.size == 0:
            raise ValueError("look-angle polynomial: need a 1-D list of coefficients")
        if scale == 0:
            raise ValueError("look-angle polynomial: zero scale")
        self.offset, self.scale = float(offset), float(scale)

    def __call__(self, C: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        u = (np.asarray(C, dtype=float) - self.offset) / self.scale
        c = self.coefficients
        v = np.zeros_like(u)
        dv = np.zeros_like(u)
        for k in range(c.size - 1, -1, -1):          # Horner, value and derivative
            dv = dv * u + v
            v = v * u + c[k]
        return v, dv / self.scale


class TableOfColumn:
    """Values given at integer columns first_column, first_column + 1, ... (one per
    detector), linearly interpolated between them and linearly extrapolated beyond."""

    def __init__(self, values: npt.ArrayLike, first_column: float = 0.0) -> None:
        self.values = np.asarray(values, dtype=float)
        if self.values.ndim != 1 or self.values.size < 2:
            raise ValueError("look-angle table: need at least two values")
        self.first_column = float(first_column)

    def __call__(self, C: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(C, dtype=float) - self.first_column
        i = np.clip(np.floor(x).astype(int), 0, self.values.size - 2)
        slope = self.values[i + 1] - self.values[i]
        return self.values[i] + (x - i) * slope, slope


class LookAngleInterior:
    """Interior of a look-angle camera: (x_c, y_c) = (g(along(C)), g(across(C))), f = 1;
    g = tan when `tangent`, else the identity."""

    focal_length = 1.0
    blocks: dict[str, tuple[str, ...]] = {}

    def __init__(self, along: ColumnFunction, across: ColumnFunction, tangent: bool = False) -> None:
        self.along, self.across, self.tangent = along, across, bool(tangent)

    def _g(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.tangent:
            t = np.tan(a)
            return t, 1.0 + t * t
        return a, np.ones_like(a)

    def _xy(self, C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        a, da = self.along(C)
        b, db = self.across(C)
        x, gx = self._g(a)
        y, gy = self._g(b)
        return x, y, gx * da, gy * db

    def correct(self, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike | None,
                C: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """(x_c, y_c) (N,), (N,) of columns C; no parameter Jacobians."""
        x, y, _, _ = self._xy(np.atleast_1d(np.asarray(C, dtype=float)))
        return x, y, {}

    def column_derivative(self, state: Mapping[str, np.ndarray], ccd: npt.ArrayLike | None,
                          C: npt.ArrayLike) -> np.ndarray:
        """d(x_c, y_c)/dC (N, 2)."""
        _, _, dx, dy = self._xy(np.atleast_1d(np.asarray(C, dtype=float)))
        return np.stack([dx, dy], -1)

    def ifov(self, C: npt.ArrayLike) -> np.ndarray:
        """Angular size of one column [rad] at C (|d(x_c, y_c)/dC| with f = 1)."""
        return np.linalg.norm(self.column_derivative({}, None, C), axis=-1)
