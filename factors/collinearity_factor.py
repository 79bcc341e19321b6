"""The pushbroom collinearity factor: one gtsam.CustomFactor per image observation.

Residual (2,) = predicted - corrected measured focal-plane position [m] (see
sensor_model), whitened by an isotropic sigma in metres of the focal plane (e.g. 1 pixel).
The factor links the non-fixed parameters of the image's blocks (trajectory, attitude,
mounting, global interior; a block with every parameter fixed is not a variable and has
no key), the blocks of the observation's own CCD and own band (band alignment of a
multi-band camera, factors.band_alignment), and the ground point (Point3, in the model's
object frame).

Speed (docs/architecture.md): the maths of all observations of an image is done in one vectorised
pass per Values (``ImageObservations.evaluate``); each callback only hands back its slice.
The batch knows the Values changed because the callback receives a different Values
object: it keeps a reference to the object it evaluated (so its identity cannot be
reused), and re-evaluates on the first callback that brings another one. Values must
therefore not be mutated in place between evaluations (pbcal's optimizer never does).
The ground points are read the same way, once per Values for all batches (PointTable).
The batches of one camera on one orbit arc that share a PointTable form one ArcImages group
when the compiled model covers them (factors.compiled_model): the first callback of a batch
at a new Values evaluates it and the members after it, up to ArcImages.WINDOW_ROWS
observations, in one kernel call, and every member of that window keeps its rows.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, cast

import gtsam
import numpy as np
import numpy.typing as npt

from . import compiled_model
from .band_alignment import BAND, time_of
from .interior import CCD
from .jitter import JITTER
from .orbit_arc import ArcOATrajectory
from .platform_models import TRAJECTORY
from .sensor_model import POINT

if TYPE_CHECKING:
    from .parameters import ParameterBlock
    from .sensor_model import ImageModel

    # (block, key): key None when the block has no variable (every parameter fixed)
    BlockKey = tuple[ParameterBlock, int | None]


FAMILIES = (CCD, BAND)      # per-observation block families, in factor-key order


class PointTable:
    """The ground points (Point3) of a set of keys at one Values, read once per Values and
    shared by the batches that observe them (each point is seen in several images)."""

    def __init__(self, keys: Iterable[int]) -> None:
        self.keys = [int(k) for k in keys]
        # the keys sorted and the row of each (rows() and at() look keys up by binary search:
        # three arrays, 24 B per point, where a dict of rows was ~65 B, ~12 B per observation)
        key_array = np.array(self.keys, dtype=np.uint64)
        self._order = np.argsort(key_array, kind="stable")
        self._sorted = key_array[self._order]
        self._values: gtsam.Values | None = None
        self._P = np.zeros((0, 3))
        self.arc_images: dict[tuple[Any, ...], ArcImages] = {}     # the batches evaluated together
        # rows of the keys among the Point3 of a Values in key order (sorted keys); the keys of
        # the Values for which that was checked and whether it held (at)
        self._rank = np.argsort(self._order)
        self._bulk: tuple[np.ndarray, bool] | None = None

    def _held(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(position in the sorted keys, held by the table) of each of `keys` (uint64)."""
        i = np.minimum(np.searchsorted(self._sorted, keys), max(self._sorted.size - 1, 0))
        return i, (self._sorted[i] == keys) if self._sorted.size else np.zeros(keys.shape, dtype=bool)

    def rows(self, keys: Iterable[int]) -> np.ndarray:
        """Rows of `keys` in the table; KeyError for a key it does not hold."""
        k = np.array([int(x) for x in keys], dtype=np.uint64)
        i, held = self._held(k)
        if not np.all(held):
            raise KeyError(int(k[np.flatnonzero(~held)[0]]))
        return self._order[i].astype(int)

    def at(self, values: gtsam.Values) -> np.ndarray:
        """(n, 3) points of `keys` at `values` (cached per Values object).

        gtsam.utilities.extractPoint3 gives every value of 3 rows of a Values first (Point3 and
        3-vectors), in key order: when no other key holds one, the table's rows are the ranks
        of its keys. That is checked on the first Values of a set of keys (every other key,
        and the points against values.atPoint3), and the set of keys compared on every later
        one (the optimizer's Values all have the same keys); a Values where the check fails
        is read key by key."""
        if values is not self._values:
            keys = np.asarray(values.keys(), dtype=np.uint64)
            if self._bulk is not None and self._bulk[1] and np.array_equal(keys, self._bulk[0]):
                self._P = gtsam.utilities.extractPoint3(values)[self._rank]
            else:
                self._P = np.array([values.atPoint3(k) for k in self.keys]).reshape(-1, 3)
                if self._bulk is None or not np.array_equal(keys, self._bulk[0]):
                    bulk = gtsam.utilities.extractPoint3(values)
                    others = keys[~self._held(keys)[1]]
                    self._bulk = keys, bool(not any(_holds_3_vector(values, k) for k in others.tolist())
                                            and np.array_equal(bulk[self._rank], self._P))
            self._values = values
        return self._P


def _holds_3_vector(values: gtsam.Values, key: int) -> bool:
    """True when the value of `key` has 3 rows (a Point3 or a 3-vector: what extractPoint3 reads)."""
    try:
        values.atPoint3(key)
    except RuntimeError:
        return False
    return True


class ArcImages:
    """The batches of one camera on one orbit arc (one propagator, one trajectory block)
    with the same differentiated columns, evaluated together in compiled passes
    (factors.compiled_model.arc_residuals): the batches read from the same PointTable, each
    block vector is read from the Values once per pass, and each batch keeps its rows of the
    result (views, no copy). What a batch gets is what its own evaluation would give (every
    observation is computed on its own).

    A pass covers the batch asked for and the members after it, up to WINDOW_ROWS
    observations (at least that batch): the fixed cost of a kernel call is paid per window
    (a few per arc and camera), and the evaluation held at once is bounded (~330 B per
    observation of residuals and Jacobians until each batch's rows are taken: a whole arc's
    was ~80 MB per camera on a long strip).

    Memory: the members' observations (CCD, column, line, point-table rows) are held once,
    concatenated for the kernel, each member's arrays its views of them
    (ImageObservations.share_rows); the arc and line times are derived from the lines at
    every pass rather than kept (16 B per observation for an O(N) numpy pass)."""

    WINDOW_ROWS = 1 << 16

    def __init__(self, table: PointTable) -> None:
        self.table = table
        self.members: list[ImageObservations] = []
        self._position: dict[int, int] = {}       # id(member) -> its index in members
        self._rows: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    @staticmethod
    def key(batch: ImageObservations) -> tuple[Any, ...] | None:
        """The group of a batch, or None when it is evaluated on its own (not covered by the
        kernels, a multi-band camera, jitter knots, no shared orbit arc)."""
        model, platform = batch.model, batch.model.platform
        trajectory = getattr(platform, "trajectory", None)
        if (not compiled_model.covers(model) or model.camera.bands or batch.knot_blocks
                or not isinstance(trajectory, ArcOATrajectory) or TRAJECTORY not in batch.blocks):
            return None
        block, key = batch.blocks[TRAJECTORY]
        need = tuple((role, tuple(np.asarray(idx).tolist())) for role, idx in batch.need.items())
        families = tuple((f, tuple(k is None for _, k in fam)) for f, fam in batch.family_blocks.items())
        return (id(model.camera), id(trajectory.view.propagator), id(block), key, need, families)

    def add(self, batch: ImageObservations) -> None:
        self._position[id(batch)] = len(self.members)
        self.members.append(batch)
        self._rows = None

    def _prepare(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The members' observations concatenated: image starts, CCD, column, line and
        point-table rows, made once (the members' arrays then become its views)."""
        if self._rows is None:
            starts = np.cumsum([0] + [b.C.size for b in self.members])
            ccd, C, L, rows = (np.concatenate([getattr(b, name) for b in self.members])
                               for name in ("ccd", "C", "L", "table_rows"))
            for b, a, e in zip(self.members, starts[:-1].tolist(), starts[1:].tolist()):
                b.share_rows(ccd[a:e], C[a:e], L[a:e], rows[a:e])
            self._rows = (starts, ccd, C, L, rows)
        return self._rows

    def window(self, batch: ImageObservations) -> tuple[int, int]:
        """(a, e): the members a..e-1 of the pass that evaluates `batch`: it and the members
        after it while their observations fit in WINDOW_ROWS (at least `batch`)."""
        starts = self._prepare()[0]
        a = self._position[id(batch)]
        e = a + 1
        while e < len(self.members) and starts[e + 1] - starts[a] <= self.WINDOW_ROWS:
            e += 1
        return a, e

    def evaluate(self, values: gtsam.Values, batch: ImageObservations, jacobians: bool = True) -> None:
        """Evaluate at `values` the window of `batch` (window) and store each member's rows;
        with `jacobians` False only the residuals (ImageObservations.residuals)."""
        starts, ccd, C, _, rows = self._prepare()
        a, e = self.window(batch)
        members = self.members[a:e]
        o0, o1 = int(starts[a]), int(starts[e])
        t, tau = [], []
        for b in members:
            trajectory = getattr(b.model.platform, "trajectory")
            assert isinstance(trajectory, ArcOATrajectory)          # ArcImages.key
            view = trajectory.view
            tau.append(b.model.tau(b.L))                            # checked against the image's span: the
            t.append(view.propagator.check_times(tau[-1], view.t_start, view.t_end, view.offset, "tau"))  # own evaluation's error
        read: dict[Any, np.ndarray] = {}
        states = [b.state(values, read) for b in members]
        first = self.members[0]
        need = dict(first.need if jacobians else first.no_columns)
        if all(k is None for _, k in first.family_blocks.get(CCD, [])):     # no CCD block is a variable:
            need[CCD] = np.zeros(0, dtype=int)                               # its Jacobian is not kept
        r, J_X, J = compiled_model.arc_residuals(first.model, states, np.concatenate(t), np.concatenate(tau),
                                                 starts[a:e + 1] - o0, ccd[o0:o1], C[o0:o1],
                                                 self.table.at(values)[rows[o0:o1]], need)
        end = 0
        for b in members:
            rows_b = slice(end, end + b.C.size)
            end = rows_b.stop
            if jacobians:
                b.store(values, r[rows_b], {POINT: J_X[rows_b], **{role: Jr[rows_b] for role, Jr in J.items()}})
            else:
                b.store_residuals(values, r[rows_b].copy())


def _uniform(a: np.ndarray) -> np.ndarray:
    """`a` (N,), or when all its entries are equal a read-only broadcast of the first (the
    same values without a per-observation copy: the band, its pixel size and the sigma of
    a single-band image measured at one sigma, 26 B per observation)."""
    return np.broadcast_to(a[0], a.shape) if a.size and np.all(a == a[0]) else a


class ImageObservations:
    """All observations of one image, evaluated together.

    model: ImageModel; blocks: {role: (ParameterBlock, key or None)} for every image-level
    block the model reads, {CCD: [(ParameterBlock, key or None) per CCD]} and, for a
    multi-band camera, {BAND: [(ParameterBlock, key or None) per band]} (key None when the
    block has no free or weighted parameter): the per-observation families, of which each
    observation reads the block of its own CCD (of the reference band) and of its own band;
    ccd, C, L: (N,) observation coordinates (pbcal pixel convention); point_keys: (N,) keys
    of the observed ground points; sigma: (N,) observation sigma [m in the focal plane];
    points: an optional PointTable holding these point keys, shared with other batches;
    band: (N,) band indices (None: all in the reference band). With a platform that is a
    factors.jitter.JitteredPlatform of an AttitudeSpline, {JITTER: [(ParameterBlock, key)
    per knot]}: every knot a variable, each observation reading the 4 knots of the support
    of its own time (its band's line time, fixed by its line).
    """

    def __init__(self, model: ImageModel, blocks: Mapping[str, Any], ccd: npt.ArrayLike, C: npt.ArrayLike,
                 L: npt.ArrayLike, point_keys: Sequence[int] | np.ndarray, sigma: npt.ArrayLike,
                 points: PointTable | None = None, band: npt.ArrayLike | None = None) -> None:
        self.model = model
        self.blocks = {r: v for r, v in blocks.items() if r not in FAMILIES + (JITTER,)}
        self.knot_blocks = list(blocks.get(JITTER, []))
        self.family_blocks = {f: list(blocks[f]) for f in FAMILIES if f in blocks}
        self.band = model.camera.check_band(band, np.shape(C)[0])
        self.ccd = np.zeros(self.band.shape, dtype=int)
        for b in np.unique(self.band):
            rows = self.band == b
            self.ccd[rows] = model.band_model(b).camera.layout.check_ccd(np.asarray(ccd)[rows])
        self.selector = {CCD: self.ccd, BAND: self.band}
        self.C = np.asarray(C, dtype=float)
        self.L = np.asarray(L, dtype=float)
        self.point_keys = [int(k) for k in point_keys]
        self.sigma = _uniform(np.broadcast_to(np.asarray(sigma, dtype=float), self.C.shape).copy())
        sizes = np.array([model.band_model(b).camera.pixel_size for b in range(len(model.camera.bands) + 1)])
        self.pixel_size = _uniform(sizes[self.band])     # (N,) pixel size of each observation's band [m]
        n = self.C.shape[0]
        if not (self.ccd.shape == self.L.shape == (n,) and len(self.point_keys) == n):
            raise ValueError("observation arrays (ccd, C, L, point keys) must have equal lengths")
        for name, arr in (("column", self.C), ("line", self.L), ("sigma", self.sigma)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"observation {name} has non-finite values at rows {np.flatnonzero(~np.isfinite(arr))[:10].tolist()}")
        if np.any(self.sigma <= 0):
            raise ValueError("observation sigmas must be positive")
        for f, count in ((CCD, model.camera.layout.n_ccd), (BAND, len(model.camera.bands) + 1)):
            if f in self.family_blocks and len(self.family_blocks[f]) != count:
                raise ValueError(f"{len(self.family_blocks[f])} {f} blocks for {count} {f}s")
        if BAND not in self.family_blocks and np.any(self.band > 0):
            raise ValueError("observations in further bands need the camera's band-alignment blocks")
        # a CCD block belongs to the reference band: observations of other bands do not read it
        # and the reference band's own alignment is the identity (its datum)
        self.reads: dict[str, np.ndarray] = {CCD: _uniform(self.band == 0), BAND: _uniform(self.band > 0)}
        self.band = self.selector[BAND] = _uniform(self.band)
        self.knot_keys: np.ndarray | None = None     # (N, 4) keys of the support knots of each observation
        if self.knot_blocks:
            spline = model.platform.series
            if len(self.knot_blocks) != spline.n_knots or any(k is None for _, k in self.knot_blocks):
                raise ValueError(f"jitter: {len(self.knot_blocks)} knot variables for a spline of {spline.n_knots} knots")
            first = spline.support(time_of(model.camera, self.band, self.L))[0]
            self.knot_index: np.ndarray = self.knot_blocks[0][0].variable_index       # the estimated axes
            self.knot_keys = np.array([int(k) for _, k in self.knot_blocks], dtype=np.uint64)[first[:, None] + np.arange(4)]
        self.table: PointTable = points if points is not None else PointTable(np.unique(self.point_keys))
        self.table_rows: np.ndarray = self.table.rows(self.point_keys)
        self.variable_roles: list[str] = [role for role, (_, key) in self.blocks.items() if key is not None]
        self.need: dict[str, np.ndarray] = {role: (block.variable_index if key is not None else np.zeros(0, dtype=int))
                     for role, (block, key) in self.blocks.items()}
        self._values: gtsam.Values | None = None
        self._r: np.ndarray | None = None
        self._J: Any = None
        self._r_values: gtsam.Values | None = None        # the residuals alone (residuals())
        self._r_only: np.ndarray | None = None
        # `need` with no column of any block: the residuals alone (ImageModel._residuals)
        self.no_columns: dict[str, np.ndarray] = {role: np.zeros(0, dtype=int) for role in
                                                   [*self.blocks, *self.family_blocks, *([JITTER] if self.knot_blocks else [])]}
        self._family_ids: dict[str, tuple[Any, ...]] = {f: (f,) + tuple((id(b), k) for b, k in fam)
                                                        for f, fam in self.family_blocks.items()}
        group_key = ArcImages.key(self)
        self.group: ArcImages | None = None
        if group_key is not None:
            self.group = self.table.arc_images.setdefault(group_key, ArcImages(self.table))
            self.group.add(self)

    def share_rows(self, ccd: np.ndarray, C: np.ndarray, L: np.ndarray, table_rows: np.ndarray) -> None:
        """Hold the observations' CCD, column, line and point-table rows as the given arrays,
        equal to its own (ArcImages._prepare: views of the group's concatenation, which then
        holds them once)."""
        self.ccd, self.C, self.L, self.table_rows = ccd, C, L, table_rows
        self.selector[CCD] = ccd

    def state(self, values: gtsam.Values, read: dict[Any, np.ndarray] | None = None) -> dict[str, np.ndarray]:
        """Full block vectors {role: vector; CCD: (n_ccd, 7); BAND: (n_bands, 4)} from
        `values` (fixed folded in). `read`: optional {key: full vector, family blocks: their
        stack} of what was already read from these values (shared by the batches of an
        ArcImages group), added to."""
        def full(block: ParameterBlock, key: int | None) -> np.ndarray:
            if key is None:
                return block.values
            if read is None:
                return block.full(values.atVector(key))
            if key not in read:
                read[key] = block.full(values.atVector(key))
            return read[key]

        s = {role: full(block, key) for role, (block, key) in self.blocks.items()}
        for f, fam in self.family_blocks.items():
            if read is None:
                s[f] = np.stack([full(b, k) for b, k in fam])
                continue
            stacked = self._family_ids[f]                         # the same blocks: stacked once
            if stacked not in read:
                read[stacked] = np.stack([full(b, k) for b, k in fam])
            s[f] = read[stacked]
        if self.knot_blocks:
            s[JITTER] = np.stack([b.full(values.atVector(k)) for b, k in self.knot_blocks])
        return s

    def family_key(self, f: str, i: int) -> BlockKey | None:
        """(block, key) of family f read by observation i, or None (no such block, not read, fixed)."""
        if f not in self.family_blocks or not self.reads[f][i]:
            return None
        block, key = self.family_blocks[f][self.selector[f][i]]
        return None if key is None else (block, key)

    def whitened_norms(self, values: gtsam.Values) -> np.ndarray:
        """u (N,): the norm of each observation's whitened residual |r / sigma| (evaluate's,
        cached): what a robust kernel weighs."""
        return np.sqrt(np.sum((self.residuals(values) / self.sigma[:, None]) ** 2, axis=1))

    def points(self, values: gtsam.Values) -> np.ndarray:
        """(N, 3) observed points at `values`."""
        return self.table.at(values)[self.table_rows]

    def evaluate(self, values: gtsam.Values) -> tuple[np.ndarray, Any]:
        """Residuals (N, 2) and, per observation, its Jacobian blocks in factor-key order;
        cached per Values: (r, (image, family, J_point, knots)) with image the Jacobians of
        the variable image-level roles, family {CCD, BAND: (N, 2, n) of each observation's
        own block, or None when no block of the family is a variable}, and knots (N, 2, 12)
        of its 4 support knots (columns 3 s + angle for knot_keys[:, s]) or None. Only the
        variable columns of the image-level blocks are differentiated (ImageModel.residuals
        `need`); the family Jacobians come whole."""
        if values is not self._values:
            if self.group is not None and compiled_model.ENABLED:
                self.group.evaluate(values, self)
            else:
                r, J = self._model_residuals(values, self.need)
                self.store(values, r, J)
        return cast(np.ndarray, self._r), self._J

    def residuals(self, values: gtsam.Values) -> np.ndarray:
        """Residuals (N, 2) at `values`: evaluate's when it holds these values, else the
        residuals alone (no Jacobian computed or kept; cached per Values like evaluate): what
        an error evaluation needs, without a second copy of the Jacobians beside the rows the
        structured solve keeps (graphs.adjustment.schur)."""
        if values is self._values:
            return cast(np.ndarray, self._r)
        if values is not self._r_values:
            if self.group is not None and compiled_model.ENABLED:
                self.group.evaluate(values, self, jacobians=False)
            else:
                r, _ = self._model_residuals(values, self.no_columns)
                self.store_residuals(values, r)
        return cast(np.ndarray, self._r_only)

    def _model_residuals(self, values: gtsam.Values, need: Mapping[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """ImageModel.residuals of these observations at `values`, differentiated in `need`'s
        columns (the evaluation of an image on its own, outside an ArcImages group)."""
        return self.model.residuals(self.state(values), self.ccd, self.C, self.L, self.points(values), need,
                                    self.band if self.model.camera.bands else None)

    def store_residuals(self, values: gtsam.Values, r: np.ndarray) -> None:
        """Keep the residuals r (N, 2) alone at `values` (residuals())."""
        self._r_values, self._r_only = values, r

    def release_jacobians(self) -> None:
        """Drop the Jacobians of the last evaluation and keep its residuals (residuals()); the
        next evaluate computes them again. The structured solve calls it once it holds the
        whitened rows (graphs.adjustment.schur.PointSchur.linearize)."""
        if self._values is not None:
            self.store_residuals(self._values, cast(np.ndarray, self._r))
        self._values, self._r, self._J = None, None, None

    def store(self, values: gtsam.Values, r: np.ndarray, J: Mapping[str, np.ndarray]) -> None:
        """Keep the residuals r (N, 2) and Jacobians {role: (N, 2, n)} (ImageModel.residuals)
        of these observations at `values` in evaluate's form."""
        image = [np.ascontiguousarray(J[role]) for role in self.variable_roles]
        family = {f: (J.get(f, np.zeros((r.shape[0], 2, len(fam[0][0].names))))
                      if any(k is not None for _, k in fam) else None)
                  for f, fam in self.family_blocks.items()}
        knots = np.ascontiguousarray(J[JITTER]) if self.knot_blocks else None
        self._r, self._J, self._values = r, (image, family, J[POINT], knots), values

    def factors(self, robust: gtsam.noiseModel.mEstimator.Base | None = None) -> list[gtsam.CustomFactor]:
        """One gtsam.CustomFactor per observation. `robust`: an optional
        gtsam.noiseModel.mEstimator (Huber, Cauchy, Tukey, ...) wrapped around each
        observation's isotropic noise model (GTSAM reweights the whitened residual)."""
        keys_image = [self.blocks[role][1] for role in self.variable_roles]
        out = []
        for i, pkey in enumerate(self.point_keys):
            noise: gtsam.noiseModel.Base = gtsam.noiseModel.Isotropic.Sigma(2, float(self.sigma[i]))
            if robust is not None:
                noise = gtsam.noiseModel.Robust.Create(robust, noise)
            candidates = [(f, self.family_key(f, i)) for f in FAMILIES]
            own = [(f, bk) for f, bk in candidates if bk is not None]
            keys = keys_image + [key for _, (_, key) in own] + [pkey]
            if self.knot_keys is not None:
                keys = keys + [int(k) for k in self.knot_keys[i]]
            columns = [(f, block.variable_index) for f, (block, _) in own]
            out.append(gtsam.CustomFactor(noise, keys, self._callback(i, columns)))
        return out

    def _callback(self, i: int, columns: list[tuple[str, np.ndarray]]) -> Callable[..., np.ndarray]:
        def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
            r, (image, family, J_point, knots) = self.evaluate(values)
            if H is not None:
                k = 0
                for J in image:
                    H[k] = J[i]
                    k += 1
                for f, idx in columns:
                    H[k] = family[f][i][:, idx]
                    k += 1
                H[k] = J_point[i]
                if knots is not None:
                    for s in range(4):
                        H[k + 1 + s] = knots[i][:, 3 * s + self.knot_index]
            return r[i]
        return error


def parameter_prior(block: ParameterBlock, key: int, exclude: Iterable[int] = ()) -> gtsam.CustomFactor | None:
    """Relative constraints of a block: a prior on its weighted parameters, or None.

    Residual = (x - x_prior) on the weighted entries of the variable vector, sigma per
    parameter. The Jacobian is a row selection of the identity. `exclude`: indices into the
    variable vector left out (their prior is carried by a joint prior over several blocks).
    """
    w = np.array([i for i in block.weighted_index if i not in set(exclude)], dtype=int)
    if w.size == 0:
        return None
    prior = block.variable_vector()[w]
    sig = block.sigmas[block.variable_index][w]
    H0 = np.eye(block.n_variables)[w]

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
        x = values.atVector(key)
        if H is not None:
            H[0] = H0
        return x[w] - prior

    return gtsam.CustomFactor(gtsam.noiseModel.Diagonal.Sigmas(sig), [key], error)
