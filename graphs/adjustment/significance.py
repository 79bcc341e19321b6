"""Significance of the estimated parameters: is each one determined by the data, or could it
be fixed at its a-priori value (or dropped from the model) without changing the solution by
more than its precision?

For every estimated parameter with a finite sigma (image, camera and orbit blocks; points
excluded), the test statistic is

    free:      t = x / s                  H0: x = 0
    weighted:  t = (x - x0) / s           H0: x = x0 (the a-priori value as a reference)

with x the adjusted value, x0 the a-priori value of the job (the block as the job gave it,
AdjustmentResult.prior_blocks) and s the SCALED sigma s = sigma0 sqrt(q_xx) (q_xx the unscaled
variance, a-priori sigma0 = 1; sigma0 a posteriori). With sigma0 estimated from the residuals,
t follows Student's t distribution with r (the redundancy) degrees of freedom under H0
(Student, "The probable error of a mean", 1908; the test of a single parameter of a
Gauss-Markov model, Koch, "Parameter Estimation and Hypothesis Testing in Linear Models",
chapter 4, hypothesis testing); the parameter is significant when |t| > t(1 - alpha / 2; r), two-sided at
alpha = 0.05 like the checkpoint bias test (statistics.bias_t_test). The scaled sigma is the
honest one when sigma0 is far from 1: the unscaled sigma then misstates the precision by the
factor sigma0.

For a weighted parameter s is the posterior sigma of x, not the sigma of the difference
x - x0 (which would hold the prior's own error): t asks whether the data determined a
correction to the a-priori value beyond the precision of the estimate, not whether the prior
value agrees with the data (that is the prior's normalised residual, graphs.analysis.reliability).
One test per parameter, no correction for testing many (the history's run comparison is the
family-wise one).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from scipy import stats

from pbcal.factors.parameters import FIXED, FREE, WEIGHTED, ParameterBlock

from .keys import parameter_label

ALPHA = 0.05
PAIR_ADVICE = ("such a pair is not separable by this geometry: fix one of the two (at its a-priori or calibrated "
               "value), or add what separates them (control spread over the image, a second look angle or pass)")


@dataclass(frozen=True)
class ParameterTest:
    """The test of one parameter (module docstring); SI values. prior_value and prior_sigma
    are None for a free parameter; t and significant None where the parameter has no finite
    sigma or the adjustment no redundancy."""

    mode: str
    prior_value: float | None
    prior_sigma: float | None
    t: float | None
    significant: bool | None


@dataclass(frozen=True)
class ParameterTests:
    """Every estimated parameter's test by label, the critical value t(1 - alpha / 2; dof)
    (None without redundancy), the degrees of freedom and alpha."""

    tests: dict[str, ParameterTest]
    critical: float | None
    dof: int
    alpha: float

    def not_significant(self) -> list[str]:
        """Labels of the parameters whose |t| is not above the critical value."""
        return [k for k, p in self.tests.items() if p.significant is False]


def parameter_tests(prior_blocks: Mapping[str, ParameterBlock], estimates: Mapping[str, float],
                    sigmas: Mapping[str, float], redundancy: int, alpha: float = ALPHA) -> ParameterTests:
    """The significance test (module docstring) of every estimated parameter of the blocks
    `prior_blocks` ({label: block as the job gave it}, AdjustmentResult.prior_blocks), with
    `estimates` {parameter label: adjusted value}, `sigmas` {parameter label: scaled sigma}
    (both SI) and the adjustment's `redundancy`."""
    dof = int(redundancy)
    critical = float(stats.t.ppf(1 - alpha / 2, dof)) if dof > 0 else None
    tests: dict[str, ParameterTest] = {}
    for label, block in prior_blocks.items():
        for name, x0, s0, mode in zip(block.names, block.values, block.sigmas, block.modes):
            if mode == FIXED:
                continue
            k = parameter_label(label, name)
            s = sigmas.get(k)
            ref = float(x0) if mode == WEIGHTED else 0.0
            t = (estimates[k] - ref) / s if s is not None and math.isfinite(s) and s > 0 else None
            tests[k] = ParameterTest(mode, None if mode == FREE else float(x0), None if mode == FREE else float(s0),
                                     None if t is None else float(t),
                                     None if t is None or critical is None else bool(abs(t) > critical))
    return ParameterTests(tests, critical, dof, alpha)
