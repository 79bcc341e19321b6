"""Initial tie points: measured points without coordinates start at the least-squares
intersection of their rays, or, with a DEM (ground.Surface), where the ray of their first
observation meets it (assemble; band_runs restarts from a preliminary solution)."""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from pbcal.factors.collinearity import RAY_CONDITION_LIMIT, intersect_ray_groups
from pbcal.factors.frames import ecef_to_geodetic
from pbcal.factors.sensor_model import ImageModel

from .ground import Surface, ids_text, on_surface, rows_by_point
from .problem import Adjustment, ImageBlocks


def initial_tie_points(adj: Adjustment, state_of: Callable[[ImageBlocks], Mapping[str, np.ndarray]],
                       models: Mapping[str, ImageModel],
                       obs: Mapping[str, Mapping[str, list[int]]] | None = None) -> dict[str, np.ndarray]:
    """{id: initial object-frame point} of measured points without coordinates: the
    least-squares intersection of their rays with the images' states `state_of(img)`
    (assemble: the initial ones; a preliminary solution's to restart from it). `obs`: the
    rows of each image's measurements by point (default computed)."""
    obs = obs if obs is not None else {img.name: rows_by_point(img.measurements) for img in adj.images}
    known = set(adj.gcp_ids) | set(adj.check_ids)
    index: dict[str, int] = {}
    group: list[int] = []
    org: list[np.ndarray] = []
    dirs: list[np.ndarray] = []
    for img in adj.images:
        m = img.measurements
        rows = np.array([r for p, rr in obs[img.name].items() if p not in known for r in rr], dtype=int)
        if rows.size == 0:
            continue
        band = np.zeros(len(m.point_ids), dtype=int) if m.band is None else np.asarray(m.band, dtype=int)
        rows = rows[np.argsort(band[rows], kind="stable")]
        for b in np.unique(band[rows]):
            rb = rows[band[rows] == b]
            o, d = models[img.name].band_model(b).rays(state_of(img), np.asarray(m.ccd)[rb],
                                                       np.asarray(m.C)[rb], np.asarray(m.L)[rb])
            org.append(o)
            dirs.append(d)
        ids_of = m.point_ids
        group += [index.setdefault(ids_of[r], len(index)) for r in rows.tolist()]     # new points numbered in order
    ids = list(index)
    if not ids:
        return {}
    X, cond = intersect_ray_groups(np.array(group), np.concatenate(org), np.concatenate(dirs), len(ids))
    single = [p for p, c in zip(ids, cond) if not np.isfinite(c)]
    if single:
        surveyed = set(adj.ground.ids)
        hint = " (surveyed points: list them as GCPs or checkpoints)" if any(p in surveyed for p in single) else ""
        raise ValueError(f"point(s) {ids_text(single)} have no coordinates and are measured in only one image; "
                         f"a tie point needs two or more{hint}")
    flat = [p for p, c in zip(ids, cond) if c >= RAY_CONDITION_LIMIT]
    if flat:
        raise ValueError(f"tie point(s) {ids_text(flat)}: rays are (nearly) parallel, cannot intersect")
    return dict(zip(ids, X))


def surface_tie_points(adj: Adjustment, state_of: Callable[[ImageBlocks], Mapping[str, np.ndarray]],
                       models: Mapping[str, ImageModel], obs: Mapping[str, Mapping[str, list[int]]],
                       ties: Mapping[str, np.ndarray], surface: Surface) -> dict[str, np.ndarray]:
    """The tie points `ties` (id -> object-frame point, their least-squares intersection)
    moved onto the surface along the ray of their first observation (first image of the job
    that measures them, its first row, reference band), started at the intersection's height."""
    out = dict(ties)
    left = set(ties)
    for img in adj.images:
        mine = [p for p in obs[img.name] if p in left]
        if not mine:
            continue
        rows = np.array([obs[img.name][p][0] for p in mine], dtype=int)
        m = img.measurements
        model = models[img.name]
        _, _, h0 = ecef_to_geodetic(model.frame.to_ecef(np.array([ties[p] for p in mine])))
        band = 0 if m.band is None else np.asarray(m.band, dtype=int)[rows]
        if np.any(band != 0):
            keep = np.flatnonzero(np.asarray(band) == 0)
            mine, rows, h0 = [mine[k] for k in keep], rows[keep], np.atleast_1d(h0)[keep]
        if not mine:
            continue
        X = on_surface(model, state_of(img), np.asarray(m.ccd)[rows], np.asarray(m.C)[rows], np.asarray(m.L)[rows],
                       surface, h0)
        out.update(zip(mine, X))
        left -= set(mine)
    return out
