"""Variables of a job: parameter blocks, their keys, initial values, priors and names.

Every use case (single image, calibration run, strip) registers its blocks here; a block
without free or weighted parameters gets no key (it is folded into the factors as
constants). ``insert`` puts the initial values and the priors of the weighted parameters
into a graph; ``estimated`` reads the solved blocks back.
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import gtsam
import numpy as np

from pbcal.factors.collinearity_factor import ImageObservations, parameter_prior

from .keys import ParameterId

if TYPE_CHECKING:
    from pbcal.factors.parameters import ParameterBlock

    from .keys import BlockId
    from .optimizer import LinearSystem


class Variables:
    def __init__(self) -> None:
        self.ids: dict[int, BlockId] = {}          # key -> keys.BlockId
        self.labels: dict[int, str] = {}           # key -> label (e.g. "trajectory", "ccd2", "attitude[pass0]")
        self.blocks: dict[int, ParameterBlock] = {}   # key -> ParameterBlock

    def add(self, block_id: BlockId, block: ParameterBlock) -> int | None:
        """Register `block` under its id (keys.BlockId); returns the key, or None if
        nothing in it is variable."""
        if block.n_variables == 0:
            return None
        key = block_id.key
        if key in self.blocks:
            raise ValueError(f"key of {block_id.label} already used by {self.labels[key]}")
        self.ids[key], self.labels[key], self.blocks[key] = block_id, block_id.label, block
        return key

    def parameter_ids(self, key: int) -> list[ParameterId]:
        """keys.ParameterId of the variables of block `key`, in variable order."""
        b = self.blocks[key]
        units = b.units or ("",) * len(b.names)
        return [ParameterId(self.ids[key], b.names[i], units[i]) for i in b.variable_index]

    @property
    def keys(self) -> list[int]:
        return list(self.blocks)

    def names(self, key: int) -> list[str]:
        return [p.label for p in self.parameter_ids(key)]

    def insert(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, joint: Collection[str] = ()) -> int:
        """Initial values and priors; returns the number of prior rows added. `joint`: labels
        of weighted parameters whose prior is a joint prior (added by the caller)."""
        rows = 0
        for key, block in self.blocks.items():
            values.insert(key, block.variable_vector())
            exclude = [i for i, n in enumerate(self.names(key)) if n in set(joint)]
            prior = parameter_prior(block, key, exclude)
            if prior is not None:
                graph.add(prior)
                rows += block.weighted_index.size - len([i for i in exclude if i in set(block.weighted_index)])
        return rows

    def estimated(self, values: gtsam.Values) -> dict[int, ParameterBlock]:
        """{key: block with the solved values}."""
        return {k: b.with_values(b.full(values.atVector(k))) for k, b in self.blocks.items()}


@dataclass
class Solution:
    """The solved factor graph of a job, for analyses after the solve (reliability,
    covariance products, reports): the graph, the solution values, its linearization, the
    elimination ordering, the variables, the point keys by point id, and the observation
    batches (ImageObservations) with the rows of the job's measurements they hold."""

    source: gtsam.NonlinearFactorGraph | Callable[[], gtsam.NonlinearFactorGraph]   # a function: made on first use
    values: gtsam.Values
    system: LinearSystem   # linear system at `values`
    ordering: gtsam.Ordering
    variables: Variables
    point_keys: dict[str, int]
    # (image name, ImageObservations, measurement rows)
    batches: list[tuple[str, ImageObservations, np.ndarray]] = field(default_factory=list)

    @property
    def graph(self) -> gtsam.NonlinearFactorGraph:
        """The solved factor graph (made from `source` on first use)."""
        if callable(self.source):
            self.source = self.source()
        return self.source

    @property
    def linear(self) -> gtsam.GaussianFactorGraph:
        """The GaussianFactorGraph of the linearization at `values`."""
        return self.system.graph
