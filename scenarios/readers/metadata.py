"""What the readers of vendor metadata share (scenarios.readers): ``TimeScale`` (ISO
times to float seconds from a midnight epoch, keeping the sub-microsecond digits),
``sampled_ephemeris`` (Lagrange ephemeris of the sample list), ``check_coverage``,
``single_array_camera`` (a one-CCD layout for look-angle cameras, f = 1, pixel size = the
angular size of a column) and ``MetadataImage``, what every reader returns."""


import datetime as _dt
import re
from dataclasses import dataclass, field

import numpy as np

from pbcal.factors.ephemeris import LagrangeEphemeris
from pbcal.factors.focal_plane import Camera, CCDLayout
from pbcal.factors.frames import ecef_to_geodetic, geodetic_to_ecef

__all__ = ["TimeScale", "MetadataImage", "sampled_ephemeris", "single_array_camera", "check_coverage"]


QUATERNION_NORM_TOLERANCE = 0.01     # |norm - 1| of an attitude quaternion read from metadata
_TIME = re.compile(r"^\s*(\d{4})-(\d{2})-(\d{2})[T ](\d{2}):(\d{2}):(\d{2}(?:\.\d*)?)\s*Z?\s*$")


class TimeScale:
    """ISO-8601 times ('2017-03-08T06:55:34.3242135Z') -> float seconds since an origin
    instant, on the time scale of the strings (the reader states UTC or TAI).

    The origin is an instant of the image (readers use the first line), so the times the
    platform evaluates are small numbers: seconds of the day (~1e5 s) would carry only
    ~1e-11 s of resolution, 0.1 micrometre-scale noise that shows up as ~1e-7 px jitter in
    ground-to-image. Differences are formed from the parsed integer and decimal parts, so no
    digit of the strings is lost."""

    def __init__(self, origin_text, source="time"):
        self.source = source
        self.origin_text = origin_text
        self._day, self._isec, self._frac = self._parse(origin_text, source)

    @staticmethod
    def _parse(text, source):
        m = _TIME.match(text or "")
        if m is None:
            raise ValueError(f"{source}: not an ISO date-time: {text!r}")
        y, mo, d, h, mi = (int(g) for g in m.groups()[:5])
        sec = m.group(6)
        isec, _, frac = sec.partition(".")
        return _dt.date(y, mo, d), h * 3600 + mi * 60 + int(isec), float("0." + frac) if frac else 0.0

    def seconds(self, text):
        """Seconds from the origin to the instant `text`."""
        day, isec, frac = self._parse(text, self.source)
        return float((day - self._day).days * 86400 + isec - self._isec) + (frac - self._frac)

    def seconds_of_day(self, sod):
        """Seconds from the origin to `sod` seconds after midnight of the origin's day."""
        return (float(sod) - self._isec) - self._frac


def sampled_ephemeris(doc, ts, points, time_tag, position, velocity, n_points):
    """LagrangeEphemeris of the ephemeris sample elements `points`: time from `time_tag`
    (ISO, through `ts`), position and velocity from the callables `position(el)`,
    `velocity(el)` (each 3 floats); samples sorted by time."""
    times = np.array([ts.seconds(doc.text(time_tag, p)) for p in points])
    pos = np.array([position(p) for p in points])
    vel = np.array([velocity(p) for p in points])
    order = np.argsort(times)
    return LagrangeEphemeris(times[order], pos[order], vel[order], n_points=n_points)


def check_coverage(path, what, times, t_first, line_period, n_lines):
    """ValueError unless the samples `times` span the image's line times (no extrapolation)."""
    t_a, t_b = sorted((t_first, t_first + (n_lines - 1) * line_period))
    if times[0] > t_a or times[-1] < t_b:
        raise ValueError(f"{path}: {what} samples cover {times[0]:.3f} .. {times[-1]:.3f} s but the image "
                         f"spans {t_a:.3f} .. {t_b:.3f} s (from its first line)")


def check_unit_quaternions(path, what, q, where):
    """ValueError naming the file unless every quaternion (rows of `q`) has a norm within
    QUATERNION_NORM_TOLERANCE of 1: a rotation is a unit quaternion (Shuster, "A survey of
    attitude representations"); readers normalise one that is slightly off, never a zero or
    far-off one, which is damaged metadata. `where[i]` tells the sample or time of row i."""
    norms = np.linalg.norm(np.asarray(q, dtype=float), axis=1)
    bad = np.flatnonzero(~(np.abs(norms - 1.0) <= QUATERNION_NORM_TOLERANCE))
    if bad.size:
        raise ValueError(f"{path}: {what} gives a quaternion of norm {norms[bad[0]]:.3g} {where[bad[0]]} "
                         f"({bad.size} of {norms.size} checked); an attitude needs unit quaternions")


def single_array_camera(name, interior, n_columns, n_lines, line_period):
    """Camera of a look-angle sensor: one CCD supplying all `n_columns`, f = 1, pixel size =
    the angular size of a column at the array centre (so focal-plane residuals divided by it
    are pixels)."""
    ifov = float(interior.ifov(np.array([(n_columns - 1) / 2.0]))[0])
    layout = CCDLayout(ifov, int(n_columns), (0,), (int(n_columns),), (0,), (0.0,), (0.0,))
    return Camera(name, 1.0, layout, float(line_period), int(n_lines))


@dataclass
class MetadataImage:
    """A vendor product read into pbcal.

    pbcal pixel (C, L) = (col - pixel_origin, row - pixel_origin) for the vendor's
    (col, row); the line L is exposed at t_first + L * line_period seconds of `time_scale`
    (whose origin is the instant of the first line, so t_first is 0 or nearly).
    `frame_points` are the vendor's own geolocated points: dicts with 'row', 'col' (vendor
    convention), 'lon', 'lat' [deg] and 'h' [m] (None when the file does not state it)."""

    path: str
    sensor: str
    model: object                  # ImageModel
    n_lines: int
    n_columns: int
    pixel_origin: float
    time_scale: TimeScale
    t_first: float
    rpc: object = None
    frame_points: list = field(default_factory=list)
    notes: dict = field(default_factory=dict)
    state: dict = field(default_factory=dict)

    def to_pbcal(self, col, row):
        return np.asarray(col, dtype=float) - self.pixel_origin, np.asarray(row, dtype=float) - self.pixel_origin

    def to_vendor(self, C, L):
        return np.asarray(C, dtype=float) + self.pixel_origin, np.asarray(L, dtype=float) + self.pixel_origin

    def image_to_ground(self, C, L, height):
        """ECEF points (N, 3) of pbcal pixels (C, L) at ellipsoidal `height` (ImageModel)."""
        C = np.atleast_1d(np.asarray(C, dtype=float))
        L = np.atleast_1d(np.asarray(L, dtype=float))
        ccd = self.model.camera.layout.ccd_of_column(C)
        return self.model.image_to_ground(self.state, ccd, C, L, height=height)

    def image_to_lonlat(self, C, L, height):
        lon, lat, _ = ecef_to_geodetic(self.image_to_ground(C, L, height))
        return lon, lat

    def ground_to_image(self, X):
        """pbcal (C, L) of ECEF points (ImageModel Newton)."""
        _, C, L = self.model.ground_to_image(self.state, X)
        return C, L

    def lonlat_to_image(self, lon, lat, h):
        return self.ground_to_image(geodetic_to_ecef(lon, lat, h))
