"""Adjustment statistics: redundancy, sigma0^2, chi-square test, bias t-test, RMSE, correlations.

- Redundancy r = observation rows + prior rows - unknowns (parametric least squares, as in
  the PRISM paper: Rodrigues, Mitishita & Ferreira, "Orientação de imagens PRISM-ALOS
  utilizando diferentes modelos de plataforma"); the unknowns are every free and weighted
  parameter and every point coordinate. A GCP's coordinates are parameters with a prior, so
  they add 3 rows and 3 unknowns each and leave r as with fixed control.
- sigma0^2 = v'Pv / r; chi-square statistic v'Pv = r sigma0^2 / sigma0_apriori^2
  (sigma0_apriori = 1), two-sided test at level alpha (the PRISM paper Tables 4, 8 quote the 97.5 %
  quantile).
- Student t test of the mean checkpoint error (the PRISM paper Eq. 24): t = (mu - 0) / s * sqrt(n),
  critical t(n - 1; 1 - alpha/2).
"""

from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import stats


@dataclass
class ChiSquareTest:
    vtpv: float
    redundancy: int
    sigma0_sq: float
    lower: float
    upper: float
    alpha: float

    @property
    def passed(self) -> bool:
        """True when vtpv lies within the test's two-sided acceptance interval."""
        return self.lower <= self.vtpv <= self.upper


def chi_square_test(vtpv: float, redundancy: int, alpha: float = 0.05) -> ChiSquareTest:
    """The global test of the variance factor: vtpv against chi^2(redundancy) at level alpha."""
    if redundancy <= 0:
        raise ValueError(f"redundancy is {redundancy}: the adjustment has no degrees of freedom")
    lo, hi = stats.chi2.ppf([alpha / 2, 1 - alpha / 2], redundancy)
    return ChiSquareTest(float(vtpv), int(redundancy), float(vtpv) / redundancy, float(lo), float(hi), alpha)


def bias_t_test(errors: npt.ArrayLike, alpha: float = 0.05) -> tuple[float, float]:
    """(t statistic, critical value) of H0: mean error = 0 (the PRISM paper Eq. 24)."""
    e = np.asarray(errors, dtype=float)
    n = e.size
    if n < 2:
        return float("nan"), float("nan")
    s = e.std(ddof=1)
    t = abs(e.mean()) / s * np.sqrt(n) if s > 0 else (0.0 if e.mean() == 0 else float("inf"))
    return float(t), float(stats.t.ppf(1 - alpha / 2, n - 1))


def rmse(x: npt.ArrayLike, axis: int = 0) -> np.ndarray:
    """Root mean square of x along `axis`."""
    x = np.asarray(x, dtype=float)
    return np.sqrt(np.mean(x * x, axis=axis))


def correlation(cov: np.ndarray) -> np.ndarray:
    """Correlation matrix of a covariance matrix."""
    s = np.sqrt(np.diag(cov))
    return cov / np.outer(s, s)


class AdjustmentSummary:
    """Shared read-outs of a solved adjustment; the class using it provides `chi2`
    (ChiSquareTest), `covariance` (unscaled, a-priori sigma0 = 1) and `parameter_names`."""

    chi2: ChiSquareTest
    covariance: np.ndarray

    @property
    @abstractmethod
    def parameter_names(self) -> list[str]:
        """The names of the covariance's rows and columns."""

    @property
    def sigma0_sq(self) -> float:
        return self.chi2.sigma0_sq

    @property
    def covariance_scaled(self) -> np.ndarray:
        """Covariance scaled by the a-posteriori sigma0^2."""
        return self.covariance * self.sigma0_sq

    @property
    def correlation(self) -> np.ndarray:
        return correlation(self.covariance)

    def sigmas(self, scaled: bool = False) -> dict[str, float]:
        """{parameter name: sigma}, unscaled or scaled by the a-posteriori sigma0."""
        c = self.covariance_scaled if scaled else self.covariance
        return dict(zip(self.parameter_names, np.sqrt(np.diag(c))))
