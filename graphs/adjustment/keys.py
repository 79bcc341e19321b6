"""Parameter identity: one structured id per block, made once by the assembler.

A ``BlockId`` names a parameter block by its kind (what it is), its owner (the image,
camera or orbit arc it belongs to) and, for a per-CCD block, the CCD index. It gives

    key     the GTSAM key (gtsam.symbol, one letter per kind, below)
    label   the name used in reports, results.json, truth.json and the history:
            kind[ccd index][ "[" owner "]" ], e.g. "interior", "ccd2", "attitude[pass0]",
            "ccd1[nadir]", "orbit[pass]", "band_NIR"; the owner is shown when the adjustment has more
            than one owner of that class (images, cameras) and always for orbit arcs
and a ``ParameterId`` (block, name, unit) gives the parameter label "label.name".

Keys:
    T(j)            trajectory block of image j;  T(ORBIT_KEY0 + a) epoch state of orbit arc a
    A(j)            attitude block of image j, or the attitude correction of product image j
    D(j)            line-time offset of product image j
    F(j)            focal-plane correction of product image j
    I(c), C(c*100+i), M(c)   interior, per-CCD and mounting blocks of camera c
    B(c*100+b)      band-alignment block of band b of camera c (b = 0: the reference band)
    J(j*KNOTS_PER_IMAGE + k)   jitter knot k of image j (roll, pitch, yaw; factors.jitter)
    P(n)            ground point n (Point3, object frame of the adjustment)
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam

TRAJECTORY_KEY, ATTITUDE_KEY, INTERIOR_KEY, CCD_KEY, MOUNTING_KEY, POINT_KEY = "T", "A", "I", "C", "M", "P"
TIME_OFFSET_KEY, FOCAL_PLANE_KEY, BAND_KEY, JITTER_KEY = "D", "F", "B", "J"
ORBIT_KEY0 = 1000
CCDS_PER_CAMERA = 100
BANDS_PER_CAMERA = 100
KNOTS_PER_IMAGE = 100000      # factors.jitter.MAX_KNOTS


def trajectory_key(j):
    return gtsam.symbol(TRAJECTORY_KEY, j)


def attitude_key(j):
    return gtsam.symbol(ATTITUDE_KEY, j)


def interior_key(c):
    return gtsam.symbol(INTERIOR_KEY, c)


def ccd_key(i, camera=0):
    return gtsam.symbol(CCD_KEY, camera * CCDS_PER_CAMERA + i)


def band_key(b, camera=0):
    return gtsam.symbol(BAND_KEY, camera * BANDS_PER_CAMERA + b)


def mounting_key(c):
    return gtsam.symbol(MOUNTING_KEY, c)


def time_offset_key(j):
    return gtsam.symbol(TIME_OFFSET_KEY, j)


def focal_plane_key(j):
    return gtsam.symbol(FOCAL_PLANE_KEY, j)


def knot_key(j, k):
    return gtsam.symbol(JITTER_KEY, j * KNOTS_PER_IMAGE + k)


def orbit_key(a):
    return trajectory_key(ORBIT_KEY0 + a)


def point_key(n):
    return gtsam.symbol(POINT_KEY, n)


def key_name(key):
    s = gtsam.Symbol(key)
    return f"{chr(s.chr())}{s.index()}"


@dataclass(frozen=True)
class BlockId:
    kind: str                 # trajectory, attitude, interior, ccd, mounting, orbit, corrections ...
    owner: str                # image id, camera name or arc name
    key: int                  # GTSAM key
    label: str                # report / results.json / history name of the block
    ccd: int | None = None          # CCD index of a per-CCD block, knot index of a jitter knot
    band: str | None = None         # band name of a band-alignment block


@dataclass(frozen=True)
class ParameterId:
    block: BlockId
    name: str
    unit: str

    @property
    def label(self):
        return f"{self.block.label}.{self.name}"


def block_label(kind, owner, show_owner, ccd=None, band=None):
    """The label rule of the module docstring (`ccd`: the CCD or jitter-knot index); a
    band-alignment block is kind "_" band, e.g. "band_NIR", "band_NIR[nadir]"."""
    base = f"{kind}{'' if ccd is None else ccd}{'' if band is None else '_' + band}"
    return f"{base}[{owner}]" if show_owner else base
