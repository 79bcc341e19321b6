"""Image -> CCD -> camera frame (the calibration paper (Rodrigues, "Aspectos teóricos da
calibração geométrica em órbita de sensores remotos imageadores lineares do tipo pushbroom")
Eq. 1-3) and the CCD layout of a linear-array camera.

Pixel convention of pbcal (every reader converts to it): column C and line L are
continuous, 0-based, with integer values at pixel *centres*: (C, L) = (0, 0) is the centre
of the first pixel of the first image line. The image line L is exposed at
t = t_first_line + L * dt.

Column mapping (stated once, used everywhere): the image is a mosaic of CCDs lying side
by side along y_s. CCD i supplies the image columns [first_column_i, first_column_i +
n_columns_i); image column C on CCD i is detector column c = C - first_column_i +
first_detector_i of a CCD with n_detectors detectors.

CCD frame (Eq. 2): y_s = (c - (n_detectors - 1) / 2) * PS, the detector column relative to the
CCD centre. Along track, the calibration paper Eq. 1 takes x_s from the sub-line fraction of L while the
time is that of the integer line; pbcal instead puts the whole of L, fraction included, into
the time t(L) and sets x_s = 0 on the CCD line. Both describe the same along-track position
(the line time dt equals one pixel of along-track motion), but the continuous form keeps
the model smooth at line boundaries, which the ground-to-image Newton iteration needs.

Camera frame (Eq. 3): (x_c, y_c, z_c) = (x_s + dx_i, y_s + dy_i, -f), with (dx_i, dy_i) the
offset of CCD i's centre from the principal point. All lengths in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

MAX_CCDS = 1000            # sanity bound of a mosaic (real focal planes have a few dozen CCDs)


@dataclass(frozen=True)
class CCDLayout:
    """Linear-array focal plane: CCDs side by side, and which image columns each supplies."""

    pixel_size: float          # PS [m], square pixels
    n_detectors: int           # detectors (columns) per CCD
    first_column: tuple[int, ...]   # first image column supplied by each CCD
    n_columns: tuple[int, ...]      # number of image columns supplied by each CCD
    first_detector: tuple[int, ...]  # detector column of each CCD at its first image column
    dx: tuple[float, ...]           # along-track offset of each CCD centre from the PP [m]
    dy: tuple[float, ...]           # across-track offset of each CCD centre from the PP [m]

    def __post_init__(self) -> None:
        n = len(self.first_column)
        for name in ("n_columns", "first_detector", "dx", "dy"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"CCD layout: {name} has {len(getattr(self, name))} entries for {n} CCDs")
        ends = np.add(self.first_column, self.n_columns)
        if np.any(np.asarray(self.first_column[1:]) != ends[:-1]):
            raise ValueError("CCD layout: image column ranges of the CCDs must be contiguous")

    @classmethod
    def mosaic(cls, n_ccd: int, n_detectors: int, overlap: int, pixel_size: float,
               n_image_columns: int | None = None, dx: Sequence[float] | None = None,
               dummy: int = 0) -> CCDLayout:
        """CCDs butted with `overlap` shared detectors; the overlaps are split at their middle.

        Each CCD has `dummy` non-imaging detectors at either end (they supply no image
        columns); the overlap counts imaging detectors. The CCD centres lie on one line
        (dy_i from the mosaic geometry, centred on the PP); the image is the central
        `n_image_columns` of the mosaic (all of it by default).
        """
        if not 1 <= n_ccd <= MAX_CCDS:
            raise ValueError(f"CCD layout: {n_ccd} CCDs is outside the sanity range 1 .. {MAX_CCDS}")
        active = n_detectors - 2 * dummy
        if active <= overlap:
            raise ValueError(f"CCD layout: {active} imaging detectors per CCD cannot overlap by {overlap}")
        pitch = active - overlap
        total = n_ccd * active - (n_ccd - 1) * overlap
        n_image_columns = total if n_image_columns is None else n_image_columns
        if n_image_columns > total:
            raise ValueError(f"{n_image_columns} image columns requested from a {total}-column mosaic")
        trim = (total - n_image_columns) // 2
        starts, counts, first_det, dys = [], [], [], []
        for i in range(n_ccd):
            lo = 0 if i == 0 else i * pitch + overlap // 2
            hi = total if i == n_ccd - 1 else (i + 1) * pitch + overlap // 2
            lo, hi = max(lo, trim), min(hi, trim + n_image_columns)
            if hi <= lo:
                continue
            starts.append(lo - trim)
            counts.append(hi - lo)
            first_det.append(lo - i * pitch + dummy)
            dys.append((i * pitch + (active - 1) / 2 - (total - 1) / 2) * pixel_size)
        n_used = len(starts)
        dx = (0.0,) * n_used if dx is None else tuple(dx)
        return cls(pixel_size, n_detectors, tuple(starts), tuple(counts), tuple(first_det), dx, tuple(dys))

    @property
    def n_ccd(self) -> int:
        return len(self.first_column)

    @property
    def n_image_columns(self) -> int:
        return int(self.first_column[-1] + self.n_columns[-1])

    def ccd_of_column(self, C: npt.ArrayLike) -> np.ndarray:
        """CCD index supplying image column C (pixel centre convention); columns outside the
        image are assigned to the nearest edge CCD."""
        C = np.asarray(C, dtype=float)
        edges = np.asarray(self.first_column[1:], dtype=float) - 0.5
        return np.searchsorted(edges, C, side="right")

    def on_detectors(self, ccd: npt.ArrayLike, C: npt.ArrayLike) -> np.ndarray:
        """True where image column C falls on a detector of CCD `ccd` (its own column range
        or, past it, the detectors it shares with its neighbour: a staggered mosaic's
        overlap seen by both CCDs)."""
        ccd = np.asarray(ccd, dtype=int)
        c = np.asarray(C, dtype=float) - np.take(self.first_column, ccd) + np.take(self.first_detector, ccd)
        return (c >= -0.5) & (c <= self.n_detectors - 0.5)

    def check_ccd(self, ccd: npt.ArrayLike) -> np.ndarray:
        ccd = np.asarray(ccd)
        bad = (ccd < 0) | (ccd >= self.n_ccd) | (ccd != np.round(ccd))
        if np.any(bad):
            raise ValueError(f"unknown CCD index {np.asarray(ccd)[bad][0]} (layout has CCDs 0..{self.n_ccd - 1})")
        return ccd.astype(int)

    def ccd_coordinates(self, ccd: npt.ArrayLike, C: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(x_s, y_s) in the frame of CCD `ccd` (the calibration paper Eq. 1, 2; x_s = 0, see module doc)."""
        ccd = np.asarray(ccd, dtype=int)
        c = np.asarray(C, dtype=float) - np.take(self.first_column, ccd) + np.take(self.first_detector, ccd)
        y_s = (c - (self.n_detectors - 1) / 2.0) * self.pixel_size
        return np.zeros_like(y_s), y_s

    def camera_coordinates(self, ccd: np.ndarray, C: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(x_c, y_c) before interior corrections: (x_s + dx_i, y_s + dy_i) (the calibration paper Eq. 3)."""
        x_s, y_s = self.ccd_coordinates(ccd, C)
        return x_s + np.take(self.dx, ccd), y_s + np.take(self.dy, ccd)


@dataclass(frozen=True)
class Band:
    """A spectral band of a multi-band camera: its own CCD set in the common focal plane
    (`layout`: its CCDs' along-track offsets dx_i and across-track offsets dy_i from the
    principal point, its pixel size) and its own line timing: band line L is exposed at
    t = t_first_line + line_delay + L * line_period, with t_first_line the time of the
    camera's (reference band's) first line. The along-track offset of the band in the focal
    plane is why it sees a ground point later (or earlier) than the reference band; the line
    delay is chosen so that the band's lines nominally cover the reference band's scene."""

    name: str
    layout: CCDLayout
    line_period: float         # dt_b [s]
    line_delay: float          # time of band line 0 after reference line 0 [s]


@dataclass(frozen=True)
class Camera:
    """One camera (view) of a pushbroom sensor: focal length, focal plane, line timing.

    Multi-band camera: `layout`, `line_period` and `line_delay` are those of the reference
    band (named `reference_band`, band index 0); `bands` the further bands (Band, indices
    1..n); a single-band camera has no further bands. Image line L of a band is exposed at
    tau = line_delay + L * line_period after the image's time origin."""

    name: str
    focal_length: float        # f [m]
    layout: CCDLayout
    line_period: float         # dt [s]
    n_lines: int               # lines of a nominal scene
    view_tilt: float = 0.0     # nominal pitch of the line of sight from nadir [rad], active sense
    line_delay: float = 0.0    # time of line 0 after the image's time origin [s]
    bands: tuple[Band, ...] = ()   # further spectral bands, band indices 1..len(bands)
    reference_band: str = "PAN"

    def __post_init__(self) -> None:
        names = self.band_names
        if len(set(names)) != len(names):
            raise ValueError(f"camera {self.name}: repeated band names in {', '.join(names)}")

    @property
    def pixel_size(self) -> float:
        return self.layout.pixel_size

    @property
    def band_names(self) -> tuple[str, ...]:
        return (self.reference_band,) + tuple(b.name for b in self.bands)

    def band_index(self, names: Sequence[str]) -> np.ndarray:
        """Band indices (N,) of band names (0: the reference band); ValueError naming an unknown band."""
        index = {n: i for i, n in enumerate(self.band_names)}
        unknown = sorted({str(n) for n in names if n not in index})
        if unknown:
            raise ValueError(f"camera {self.name}: unknown band(s) {', '.join(unknown)}; "
                             f"bands: {', '.join(self.band_names)}")
        return np.array([index[n] for n in names], dtype=int)

    def check_band(self, band: npt.ArrayLike | None, n: int) -> np.ndarray:
        """Band indices (n,) as int (all 0 when `band` is None); ValueError for an unknown index."""
        if band is None:
            return np.zeros(n, dtype=int)
        band = np.asarray(band)
        bad = (band < 0) | (band > len(self.bands)) | (band != np.round(band))
        if band.shape != (n,) or np.any(bad):
            raise ValueError(f"camera {self.name}: band indices must be {n} integers in 0..{len(self.bands)}")
        return band.astype(int)

    def band_camera(self, b: int) -> Camera:
        """The camera as seen by band b: the band's layout and line timing, the common optics
        (b = 0: this camera)."""
        if b == 0:
            return self
        band = self.bands[b - 1]
        n_lines = max(1, int(round(self.n_lines * self.line_period / band.line_period)))
        return Camera(f"{self.name}/{band.name}", self.focal_length, band.layout, band.line_period, n_lines,
                      self.view_tilt, self.line_delay + band.line_delay, (), band.name)


def in_image(camera: Camera, C: np.ndarray, L: np.ndarray) -> np.ndarray:
    """Columns and lines (pbcal pixel convention) inside the image: -0.5 <= C <= n_columns - 0.5
    and -0.5 <= L <= n_lines - 0.5 (the pixels' outer edges)."""
    ncol, nlin = camera.layout.n_image_columns, camera.n_lines
    return (C >= -0.5) & (C <= ncol - 0.5) & (L >= -0.5) & (L <= nlin - 0.5)
