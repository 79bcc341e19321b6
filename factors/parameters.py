"""Parameter blocks: named parameters, each free, fixed or weighted.

A block (platform trajectory, attitude, interior orientation, ...) is a vector of named
parameters. Each parameter has one of three modes:

- ``free``: estimated, no prior;
- ``fixed``: absolute constraint, *not* a variable: its value is folded into the factors
  as a constant;
- ``weighted``: relative constraint: estimated, with a prior (value, sigma).

The GTSAM variable of a block holds only its non-fixed parameters, in block order.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

FREE, FIXED, WEIGHTED = "free", "fixed", "weighted"
MODES = (FREE, FIXED, WEIGHTED)

# what a block constructor takes for the values (or sigmas) and the modes of its parameters:
# a dict by parameter name or the full sequence in block order
ValueSpec = Mapping[str, float] | Sequence[float] | np.ndarray
ModeSpec = Mapping[str, str] | Sequence[str]


class UnknownParameterError(ValueError):
    """A parameter name that the block does not have (bad input: the message lists the
    names it has). A ValueError, not a KeyError, so callers treat it as bad input."""


@dataclass(init=False)
class ParameterBlock:
    """Named parameter vector with per-parameter modes.

    names: parameter names in block order; values: current (or a-priori) values;
    modes: one of MODES per parameter (default all free); sigmas: prior sigma per
    parameter, used only where the mode is ``weighted``. The constructor takes any
    sequences and stores tuples and float arrays.
    """

    names: tuple[str, ...]
    values: np.ndarray
    modes: tuple[str, ...]
    sigmas: np.ndarray
    units: tuple[str, ...] | None = field(default=None, compare=False)

    def __init__(self, names: Sequence[str], values: npt.ArrayLike, modes: Sequence[str] | None = None,
                 sigmas: npt.ArrayLike | None = None, units: tuple[str, ...] | None = None) -> None:
        self.names = tuple(names)
        self.values = np.array(values, dtype=float).reshape(-1)
        self.units = units
        n = len(self.names)
        if self.values.shape != (n,):
            raise ValueError(f"block {self.names}: {self.values.size} values for {n} names")
        if not np.all(np.isfinite(self.values)):
            bad = [nm for nm, v in zip(self.names, self.values) if not np.isfinite(v)]
            raise ValueError(f"parameter(s) {', '.join(bad)} are not finite")
        self.modes = tuple(modes) if modes is not None else (FREE,) * n
        self.sigmas = (np.full(n, np.nan) if sigmas is None
                       else np.array(sigmas, dtype=float).reshape(-1))
        if len(self.modes) != n or self.sigmas.shape != (n,):
            raise ValueError(f"block {self.names}: {len(self.modes)} modes and {self.sigmas.size} sigmas "
                             f"for {n} parameters")
        for nm, mode, s in zip(self.names, self.modes, self.sigmas):
            if mode not in MODES:
                raise ValueError(f"parameter {nm}: unknown mode {mode!r} (use one of {', '.join(MODES)})")
            if mode == WEIGHTED and not (np.isfinite(s) and s > 0):
                raise ValueError(f"parameter {nm} is weighted but has no positive sigma ({s})")

    @property
    def variable_index(self) -> np.ndarray:
        """Indices (into the block) of the parameters that are GTSAM variables."""
        return np.array([i for i, m in enumerate(self.modes) if m != FIXED], dtype=int)

    @property
    def variable_names(self) -> tuple[str, ...]:
        return tuple(self.names[i] for i in self.variable_index)

    @property
    def weighted_index(self) -> np.ndarray:
        """Indices *into the variable vector* of the weighted parameters."""
        return np.array([k for k, i in enumerate(self.variable_index) if self.modes[i] == WEIGHTED], dtype=int)

    @property
    def n_variables(self) -> int:
        return len(self.variable_index)

    def variable_vector(self) -> np.ndarray:
        return self.values[self.variable_index].copy()

    def full(self, variable_vector: npt.ArrayLike) -> np.ndarray:
        """Block vector with the fixed values in place and the variables filled in."""
        p = self.values.copy()
        p[self.variable_index] = variable_vector
        return p

    def with_mode(self, name: str, mode: str, value: float | None = None,
                  sigma: float | None = None) -> ParameterBlock:
        """A copy with one parameter's mode (and optionally value / prior sigma) changed;
        UnknownParameterError (a ValueError) naming the block's parameters if `name` is not one."""
        if name not in self.names:
            raise UnknownParameterError(f"unknown parameter {name!r}; block has {', '.join(self.names)}")
        i = self.names.index(name)
        modes = list(self.modes)
        modes[i] = mode
        values = self.values.copy()
        sigmas = self.sigmas.copy()
        if value is not None:
            values[i] = value
        if sigma is not None:
            sigmas[i] = sigma
        return ParameterBlock(self.names, values, modes, sigmas, self.units)

    def with_values(self, values: npt.ArrayLike) -> ParameterBlock:
        return ParameterBlock(self.names, values, self.modes, self.sigmas, self.units)


def named_block(kind: str, names: tuple[str, ...], units: tuple[str, ...], base: Sequence[float] | np.ndarray,
                values: ValueSpec | None = None, modes: ModeSpec | None = None,
                sigmas: ValueSpec | None = None) -> ParameterBlock:
    """A ParameterBlock of `names` (all fixed at `base` by default). `values`, `modes`,
    `sigmas`: None (the defaults), dicts by name, or full sequences; a name the block does not
    have raises UnknownParameterError naming the `kind` of block and the names it has."""
    def full(spec: ValueSpec | ModeSpec | None, default: Sequence[float] | Sequence[str] | np.ndarray) -> list:
        if spec is None:
            return list(default)
        if isinstance(spec, dict):
            unknown = set(spec) - set(names)
            if unknown:
                raise UnknownParameterError(f"unknown {kind} parameter(s) {', '.join(sorted(unknown))}; "
                                            f"known: {', '.join(names)}")
            return [spec.get(n, d) for n, d in zip(names, default)]
        return list(spec)
    return ParameterBlock(names, full(values, base), full(modes, [FIXED] * len(names)),
                          full(sigmas, [np.nan] * len(names)), units)
