"""The terrain and the matching options of a job: ``[dem]`` (a DEM with its geoid grid and an
optional height-prior sigma, scenarios.dem) and ``[matching]`` (the options of ``pbcal match``,
graphs.jobs.matching); their keys, units and defaults are documented in docs/job-file.md.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from pbcal.scenarios.dem import DEM, read_dem
from pbcal.scenarios.files import FileError

from ..adjustment.ground import Surface
from .schema import TABLES, Doc

SIGMA_M = (0.01, 1000.0)          # sanity range of a height prior's sigma [m]


@dataclass(frozen=True)
class MatchingOptions:
    """[matching] (docs/job-file.md): features per image, ratio test, search half-window [px],
    least-squares template half-size [px], fewest inliers per pair, outlier threshold [robust sigmas];
    reference chips (graphs.jobs.matching.measure_chips): template half-size, NCC search half-size [px]."""

    max_features: int = 8000
    ratio: float = 0.8
    window_px: float = 30.0
    refine_half_px: int = 7
    min_matches: int = 20
    outlier_threshold: float = 3.0
    chip_half_px: int = 12
    chip_search_px: int = 15


# key -> (type, lowest, highest, open interval)
MATCHING_BOUNDS: dict[str, tuple[type, float, float, bool]] = {
    "max_features": (int, 100, 200_000, False), "ratio": (float, 0.0, 1.0, True),
    "window_px": (float, 1.0, 2000.0, False), "refine_half_px": (int, 3, 30, False),
    "min_matches": (int, 8, 1_000_000, False), "outlier_threshold": (float, 1.0, 20.0, False),
    "chip_half_px": (int, 3, 50, False), "chip_search_px": (int, 1, 200, False)}


def matching_of(doc: Doc, d: Mapping[str, Any]) -> MatchingOptions:
    """MatchingOptions of the job's [matching] table (defaults where a key is absent)."""
    t = doc.table(d.get("matching", {}), "matching", TABLES["[matching]"])
    kw: dict[str, Any] = {}
    for key, (kind, lo, hi, open_) in MATCHING_BOUNDS.items():
        v = doc.get(t, key, "matching", kind, required=False)
        if v is None:
            continue
        if (open_ and not lo < v < hi) or (not open_ and not lo <= v <= hi):
            raise doc.err(f"matching.{key}", f"must lie in {'(' if open_ else '['}{lo:g}, {hi:g}{')' if open_ else ']'}, "
                          f"got {v}")
        kw[key] = v
    return MatchingOptions(**kw)


def dem_of(doc: Doc, d: Mapping[str, Any], base: str) -> tuple[DEM, Surface, list[str]] | None:
    """(DEM with ellipsoidal heights, its Surface for the assembler, the files read) of the [dem] table, or
    None without one. The DEM file and the geoid grid are read here: errors name the key and
    the file."""
    if "dem" not in d:
        return None
    t = doc.table(d["dem"], "dem", TABLES["[dem]"])
    path = os.path.join(base, os.path.expanduser(doc.get(t, "file", "dem", str)))
    geoid = doc.get(t, "geoid", "dem", str, required=False)
    sigma = doc.positive(t, "sigma_m", "dem", float, required=False)
    if sigma is not None and not SIGMA_M[0] <= sigma <= SIGMA_M[1]:
        raise doc.err("dem.sigma_m", f"{sigma:g} m is outside the sanity range [{SIGMA_M[0]:g}, {SIGMA_M[1]:g}] m")
    if not os.path.isfile(path):
        raise doc.err("dem.file", f"{path}: DEM file not found" if not os.path.exists(path) else
                      f"{path}: not a regular file")
    try:
        dem = read_dem(path)
    except FileError as exc:
        raise doc.err("dem.file", str(exc)) from None
    files = [path]
    if geoid is not None:
        grid = os.path.join(base, os.path.expanduser(geoid))
        files.append(grid)
        try:
            dem = dem.ellipsoidal(grid)
        except FileError as exc:
            raise doc.err("dem.geoid", str(exc)) from None
    elif dem.datum != "WGS84 ellipsoid" and not path.lower().endswith((".tif", ".tiff")):
        raise doc.err("dem.geoid", f"missing key: {path} gives heights above the {dem.datum}; name its geoid grid "
                      f"(e.g. egm96_15.gtx) or give an ellipsoidal DEM")
    else:
        dem = DEM(dem.heights, dem.lon0, dem.lat0, dem.dlon, dem.dlat, "WGS84 ellipsoid", dem.path)
    return dem, Surface(dem.height, sigma, path), files
