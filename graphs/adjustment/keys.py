"""Parameter identity: one structured id per block, made once by the assembler.

A ``BlockId`` names a parameter block by its kind (what it is), its owner (the image,
camera or orbit arc it belongs to) and, for a per-CCD block, the CCD index (of a jitter knot,
the knot index; of a band-alignment block, the band name). It gives

    key     the GTSAM key (gtsam.symbol, one letter per kind, below)
    label   the name used in reports, results.json, truth.json and the history (block_label):
            kind[ccd index][_band][ "[" owner "]" ], e.g. "interior", "ccd2", "attitude[pass0]",
            "ccd1[nadir]", "orbit[pass]", "band_NIR"; the owner is shown when the adjustment has more
            than one owner of that class (images, cameras) and always for orbit arcs
and a ``ParameterId`` (block, name, unit) gives the parameter label "label.name".

``parse_label`` is the one way back from a label: parameter names never hold "." or "]"
and kinds never "[", so a label is read from the right -- the name after the last ".", the
owner between the first "[" and the last "]" before it -- and every image, camera and arc
id round-trips (ids are free strings: ".", "[", "]" and blanks included). Band names may not
hold "[" (graphs.jobs.schema refuses them).

Keys:
    T(j)            trajectory block of image j;  T(ORBIT_KEY0 + a) epoch state of orbit arc a
    A(j)            attitude block of image j, or the attitude correction of product image j
    D(j)            line-time offset of product image j
    F(j)            focal-plane correction of product image j
    R(j)            RPC bias-compensation block of RPC image j (factors.rpc_image)
    I(c), C(c*100+i), M(c)   interior, per-CCD and mounting blocks of camera c
    B(c*100+b)      band-alignment block of band b of camera c (b = 0: the reference band)
    J(j*KNOTS_PER_IMAGE + k)   jitter knot k of image j (roll, pitch, yaw; factors.jitter)
    P(n)            ground point n (Point3, object frame of the adjustment)
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass

import gtsam

from pbcal.factors.interior import CCD, INTERIOR
from pbcal.factors.mounting import MOUNTING

TRAJECTORY_KEY, ATTITUDE_KEY, INTERIOR_KEY, CCD_KEY, MOUNTING_KEY, POINT_KEY = "T", "A", "I", "C", "M", "P"
TIME_OFFSET_KEY, FOCAL_PLANE_KEY, BAND_KEY, JITTER_KEY, RPC_BIAS_KEY = "D", "F", "B", "J", "R"
ORBIT_KEY0 = 1000
CCDS_PER_CAMERA = 100
BANDS_PER_CAMERA = 100
KNOTS_PER_IMAGE = 100000      # factors.jitter.MAX_KNOTS
CAMERA_KINDS = (INTERIOR, CCD, MOUNTING)     # the camera blocks shared across campaigns (the history's)


def trajectory_key(j: int) -> int:
    return gtsam.symbol(TRAJECTORY_KEY, j)


def attitude_key(j: int) -> int:
    return gtsam.symbol(ATTITUDE_KEY, j)


def interior_key(c: int) -> int:
    return gtsam.symbol(INTERIOR_KEY, c)


def ccd_key(i: int, camera: int = 0) -> int:
    return gtsam.symbol(CCD_KEY, camera * CCDS_PER_CAMERA + i)


def band_key(b: int, camera: int = 0) -> int:
    return gtsam.symbol(BAND_KEY, camera * BANDS_PER_CAMERA + b)


def mounting_key(c: int) -> int:
    return gtsam.symbol(MOUNTING_KEY, c)


def time_offset_key(j: int) -> int:
    return gtsam.symbol(TIME_OFFSET_KEY, j)


def focal_plane_key(j: int) -> int:
    return gtsam.symbol(FOCAL_PLANE_KEY, j)


def rpc_bias_key(j: int) -> int:
    return gtsam.symbol(RPC_BIAS_KEY, j)


def knot_key(j: int, k: int) -> int:
    return gtsam.symbol(JITTER_KEY, j * KNOTS_PER_IMAGE + k)


def orbit_key(a: int) -> int:
    return trajectory_key(ORBIT_KEY0 + a)


def point_key(n: int) -> int:
    return gtsam.symbol(POINT_KEY, n)


def key_name(key: int) -> str:
    s = gtsam.Symbol(key)
    return f"{chr(s.chr())}{s.index()}"


@dataclass(frozen=True)
class BlockId:
    kind: str                 # trajectory, attitude, interior, ccd, mounting, orbit, band, jitter ...
    owner: str                # image id, camera name or arc name
    key: int                  # GTSAM key
    show_owner: bool          # the label names the owner (block_label)
    ccd: int | None = None    # CCD index of a per-CCD block, knot index of a jitter knot
    band: str | None = None   # band name of a band-alignment block

    @property
    def label(self) -> str:
        """Report / results.json / history name of the block (block_label)."""
        return block_label(self.kind, self.owner, self.show_owner, self.ccd, self.band)

    def identity(self) -> dict:
        """{kind, owner, ccd, band}: what results.json and the history keep beside the label."""
        return {"kind": self.kind, "owner": self.owner, "ccd": self.ccd, "band": self.band}


@dataclass(frozen=True)
class ParameterId:
    block: BlockId
    name: str
    unit: str

    @property
    def label(self) -> str:
        return parameter_label(self.block.label, self.name)


def block_label(kind: str, owner: str | None, show_owner: bool, ccd: int | None = None,
                band: str | None = None) -> str:
    """The label rule of the module docstring (`ccd`: the CCD or jitter-knot index); a
    band-alignment block is kind "_" band, e.g. "band_NIR", "band_NIR[nadir]"."""
    base = f"{kind}{'' if ccd is None else ccd}{'' if band is None else '_' + band}"
    return f"{base}[{owner}]" if show_owner else base


def parameter_label(block: str, name: str) -> str:
    """The label of parameter `name` of the block labelled `block`: "block.name"."""
    return f"{block}.{name}"


def labelled(block: str, names: Iterable[str], values: Iterable[float]) -> dict[str, float]:
    """{label.name: value} of the parameters `names` of the block labelled `block` (block_label),
    e.g. the truth of a simulated block."""
    return {parameter_label(block, n): float(v) for n, v in zip(names, values)}


@dataclass(frozen=True)
class Label:
    """A parameter label taken apart (parse_label); owner None when the label shows none."""
    kind: str
    owner: str | None
    ccd: int | None
    band: str | None
    name: str

    @property
    def block(self) -> str:
        """The block's label (block_label)."""
        return block_label(self.kind, self.owner, self.owner is not None, self.ccd, self.band)


_BASE = re.compile(r"(?:(band)_(.*)|([a-z_]*[a-z])(\d*))")


def parse_label(label: str) -> Label:
    """The parts of a parameter label "kind[ccd][_band][[owner]].name" (module docstring: read
    from the right); ValueError naming the label when it is none."""
    block, dot, name = label.rpartition(".")
    if not dot or not name or "]" in name:
        raise ValueError(f"{label!r} is not a parameter label (block.name)")
    owner = None
    if "[" in block:
        if not block.endswith("]"):
            raise ValueError(f"{label!r} is not a parameter label (an owner is kind[owner])")
        block, owner = block[:block.index("[")], block[block.index("[") + 1:-1]
    m = _BASE.fullmatch(block)
    if m is None:
        raise ValueError(f"{label!r} is not a parameter label (kind[ccd][_band][[owner]].name)")
    if m.group(1):
        return Label(m.group(1), owner, None, m.group(2), name)
    return Label(m.group(3), owner, int(m.group(4)) if m.group(4) else None, None, name)
