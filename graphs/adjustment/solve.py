"""The solve step every builder shares: ordering, design check, LM, covariance.

Ordering (docs/architecture.md): the ground points first, then the non-point blocks in the order the
builder gives (images before the camera blocks), so that the non-point blocks sit in the
root of the Bayes tree. Before solving, the rank check (estimability.check_rank, points
eliminated per point) refuses a singular design with the names of the parameters it cannot
separate. Then the project's LM loop; the joint covariance of all non-point blocks from the
final linearization (unscaled, a-priori sigma0 = 1: from the QR Bayes tree, or from the reduced
system of schur.PointSchur when the assembler's structure applies) is made when it is first
asked for (Solved.covariance).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import gtsam
import numpy as np

from .estimability import check_rank, check_rank_structured
from .keys import key_name
from .optimizer import Iteration, LMParams, LMResult, OptimizationError, key_dimensions, levenberg_marquardt

if TYPE_CHECKING:
    from .variables import Variables
    from .schur import SchurSystem


class ParameterNames(Mapping[int, list[str]]):
    """key -> parameter names: the non-point blocks' (`nonpoint`) and the ground points'
    (<point id>.X/Y/Z, or <key name>.X/Y/Z for a point without an id), in that order. A
    point's names are made when looked up: a list of three names per point is ~300 B (~50 B
    per observation of a block) held for the whole run, where only the messages of a
    singular design read them. `points`: {point id: key} (referenced, not copied; its
    inverse is made on the first look-up of a point) or the point keys."""

    def __init__(self, nonpoint: Mapping[int, list[str]], points: Mapping[str, int] | Iterable[int]) -> None:
        self.nonpoint = nonpoint
        self._by_id: Mapping[str, int] | None = points if isinstance(points, Mapping) else None
        self._ids: dict[int, str | None] | None = None if self._by_id is not None else dict.fromkeys(
            int(k) for k in cast("Iterable[int]", points))

    def _point_ids(self) -> dict[int, str | None]:
        """{point key: its id (None: named by its key)}, made once."""
        if self._ids is None:
            self._ids = {int(k): p for p, k in cast("Mapping[str, int]", self._by_id).items()}
        return self._ids

    def __getitem__(self, key: int) -> list[str]:
        if key in self.nonpoint:
            return self.nonpoint[key]
        ids = self._point_ids()
        if key not in ids:
            raise KeyError(key)
        name = ids[key]
        return [f"{key_name(key) if name is None else name}.{a}" for a in "XYZ"]

    def __iter__(self) -> Iterator[int]:
        yield from self.nonpoint
        yield from (self._point_ids() if self._by_id is None else (int(k) for k in self._by_id.values()))

    def __len__(self) -> int:
        return len(self.nonpoint) + len(self._by_id if self._by_id is not None else self._point_ids())


@dataclass
class Solved:
    result: LMResult
    keys: list[int]                  # the non-point keys, in covariance order
    names_by_key: Mapping[int, list[str]]   # key -> parameter names (points: <id>.X/Y/Z, ParameterNames)
    dims: Mapping[int, int]          # key -> dimension (optimizer.KeyDimensions)
    ordering: gtsam.Ordering         # the ordering used
    condition: float                 # of the column-normalised reduced Jacobian
    what: str                        # the job, named in error messages
    _covariance: np.ndarray | None = field(default=None, repr=False)

    @property
    def covariance(self) -> np.ndarray:
        """(n, n) joint covariance of `keys`, unscaled, from the final linearisation; made on
        first use (the whole matrix of a large block is what a caller asks for, not what the
        solve needs: the structured system gives blocks of it from its selected inverse).
        OptimizationError when it cannot be made."""
        if self._covariance is None:
            try:
                self._covariance = self.result.system.covariance(self.keys)
            except (RuntimeError, OptimizationError) as exc:
                raise OptimizationError(f"{self.what} failed: {exc}") from None
        return self._covariance

    @property
    def parameter_names(self) -> list[str]:
        return [n for k in self.keys for n in self.names_by_key[k]]

    @property
    def n_unknowns(self) -> int:
        return sum(self.dims.values())


def solve(graph: gtsam.NonlinearFactorGraph | None, values: gtsam.Values, var: Variables,
          point_keys: Iterable[int] | dict[str, int], what: str, block_order: Iterable[int] | None = None,
          lm: LMParams | None = None, progress: Callable[[Iteration], object] | None = None,
          error: Callable[[gtsam.Values], float] | None = None,
          linearize: Callable[[gtsam.Values], gtsam.GaussianFactorGraph] | None = None,
          diagonal: Callable[[gtsam.GaussianFactorGraph], dict[int, np.ndarray] | None] | None = None,
          system: Callable[[gtsam.Values], SchurSystem] | None = None) -> Solved:
    """Solve `graph` from `values` (see module docstring; `graph` may be None when `error` and
    `linearize` are given). `var`: variables.Variables;
    `point_keys`: the ground-point keys, or {point id: key} (messages then name the points by
    their ids); `what`: the job named in error messages;
    `block_order`: the non-point keys in elimination order (default: var.keys); `error`, `linearize`:
    optional vectorised graph.error and graph.linearize (optimizer.levenberg_marquardt), the
    latter also for the rank check; `diagonal`: its diag(J'J) (levenberg_marquardt); `system`: the
    linear system with the points eliminated first (schur.PointSchur.linearize), used by LM and
    for the covariance when given.

    Raises SingularDesignError (a ValueError) for a singular design, ModelDomainError when
    a model refuses the initial values, OptimizationError when LM or the covariance fails or
    LM does not converge (optimizer: lambda's bound is convergence only at a stationary
    point); any other exception of a model propagates unchanged."""
    keys = list(block_order) if block_order is not None else var.keys
    names_by_key = ParameterNames({k: var.names(k) for k in keys}, point_keys)
    point_keys = list(point_keys.values()) if isinstance(point_keys, dict) else list(point_keys)
    ordering = gtsam.Ordering()
    for k in point_keys + keys:
        ordering.push_back(k)
    dims = key_dimensions(values)
    graph = cast(gtsam.NonlinearFactorGraph, graph)    # None only with `error` and `linearize`, its only uses
    linearize = linearize or graph.linearize
    if system is not None:
        linear_system = system
        first = [system(values)]
        condition = check_rank_structured(first[0], names_by_key)

        def system(v: gtsam.Values) -> SchurSystem:   # LM's first linearization is the rank check's (then dropped)
            return first.pop() if first and v is values else linear_system(v)
    else:
        condition = check_rank(linearize(values), names_by_key, dims, point_keys=point_keys)
    try:                             # a model's own exception (a bug) propagates unchanged
        res = levenberg_marquardt(graph, values, ordering, lm or LMParams(), progress, error=error,
                                  linearize=linearize, diagonal=diagonal, system=system)
    except OptimizationError as exc:
        raise OptimizationError(f"{what} failed: {exc}") from None
    if not res.converged:
        params = lm or LMParams()
        if len(res.iterations) >= params.max_iterations:
            raise OptimizationError(f"{what} did not converge within the iteration limit ([solver] max_iterations "
                                    f"= {params.max_iterations}; error {res.error:.6g}): raise max_iterations if it "
                                    f"was still improving; otherwise the design may be too weak for its free "
                                    f"parameters")
        raise OptimizationError(f"{what} did not converge: {res.reason} (error {res.error:.6g}); "
                                f"the design may be too weak for its free parameters")
    return Solved(res, keys, names_by_key, dims, ordering, condition, what)
