"""What ``pbcal report`` checks before it renders a result folder: that the files the reports
are rendered from are the ones pbcal wrote, and that the statistics of results.json agree
with each other. A report states what pbcal computed; it is never rendered from numbers
pbcal did not compute.

Edited files (check_unedited): results.json, residuals.csv and checkpoints.csv are compared
with their size and sha256 in the folder's manifest (.pbcal-manifest.json, scenarios.manifest).
A file that differs, or that the manifest does not list, is refused (ResultsEdited, a
ValueError: exit code 2), and nothing is written, the manifest included: pbcal report does
not render edited results, with a banner or otherwise (rerun ``pbcal run`` instead). A folder
without a valid manifest (written by hand, or by a version before manifests) has nothing to
compare with; only the checks below apply to it.

Consistent statistics (check_statistics; the global test of the variance factor, Koch,
"Parameter Estimation and Hypothesis Testing in Linear Models", 4.3 and 4.6.2, as
graphs.adjustment.statistics.chi_square_test computes it):

- every number of "statistics" and every estimate's value and sigma is finite, the redundancy
  r a whole number >= 1 and v'Pv >= 0;
- sigma0_sq = v'Pv / r and sigma0 = sqrt(sigma0_sq);
- chi2_band_95 = the 2.5 % and 97.5 % quantiles of chi^2(r), sigma0_band_95 = sqrt(band / r);
- chi2_pass = (v'Pv within chi2_band_95), or null only with a robust kernel (no chi-square test);
- covariance_unscaled and correlation are finite n x n matrices, n = len(parameters).

A violation is a ValueError naming results.json and the key.
"""

import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from pbcal.scenarios.manifest import MANIFEST, manifest_entries, read_manifest

from ..adjustment.statistics import chi_square_test

RENDERED_FROM = ("results.json", "residuals.csv", "checkpoints.csv")     # the files the reports are made of
_REL = 1e-9           # relative tolerance of a figure recomputed from the others (JSON keeps 17 digits)


class ResultsEdited(ValueError):
    """A file of a result folder that is not the one pbcal wrote (its manifest says otherwise)."""


def check_unedited(folder: str, names: Sequence[str] = RENDERED_FROM) -> None:
    """ResultsEdited when one of `names` in `folder` differs from, or is missing in, the
    folder's manifest; nothing when the folder has no valid manifest (module docstring)."""
    doc = read_manifest(folder)
    if doc is None:
        return
    for name in names:
        path = os.path.join(folder, name)
        if not os.path.isfile(path):
            continue                          # the reader says the file is missing
        listed = doc["files"].get(name)
        if listed is None:
            raise ResultsEdited(f"{path}: not listed in {os.path.join(folder, MANIFEST)}: not a file pbcal wrote "
                                f"into this result folder; pbcal report renders only the results pbcal wrote "
                                f"(run the job again with pbcal run)")
        now = manifest_entries(folder, [name])[name]
        if now.get("size") != listed.get("size") or now.get("sha256") != listed.get("sha256"):
            raise ResultsEdited(f"{path}: edited or damaged since pbcal wrote it (its sha256 differs from "
                                f"{os.path.join(folder, MANIFEST)}); pbcal report renders only the results "
                                f"pbcal wrote (run the job again with pbcal run); nothing was written")


def _finite(path: str, key: str, value: Any) -> float:
    if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)):
        raise ValueError(f"{path}: damaged: {key} is {value!r}, not a finite number")
    return float(value)


def _agrees(path: str, key: str, value: float, expected: float, how: str) -> None:
    if not math.isclose(value, expected, rel_tol=_REL, abs_tol=1e-300):
        raise ValueError(f"{path}: inconsistent: {key} is {value!r} but {how} gives {expected!r}; the file was "
                         f"edited or damaged")


def _matrix(path: str, key: str, value: Any, n: int) -> None:
    try:
        m = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: damaged: {key} is not a matrix of numbers") from None
    if m.shape != (n, n) and not (n == 0 and m.size == 0):
        raise ValueError(f"{path}: inconsistent: {key} has shape {'x'.join(map(str, m.shape))}, not {n}x{n} "
                         f"(one row and column per entry of 'parameters')")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{path}: damaged: {key} holds a value that is not a finite number")


def check_statistics(path: str, doc: Mapping[str, Any]) -> None:
    """ValueError naming `path` (results.json) and the key when the statistics, estimates or
    covariance of the results document `doc` (already checked for its keys and types by
    result_folder.read_results) are not finite or disagree (module docstring)."""
    st = doc["statistics"]
    for key in ("n_obs", "redundancy", "vtpv", "sigma0_sq", "sigma0", "n_observations", "n_prior_rows",
                "n_unknowns"):
        _finite(path, f"statistics.{key}", st[key])
    if not (isinstance(st["condition_number"], (int, float)) and st["condition_number"] >= 1):
        raise ValueError(f"{path}: damaged: statistics.condition_number is {st['condition_number']!r}, "
                         f"not a number >= 1")
    r, vtpv = st["redundancy"], float(st["vtpv"])
    if r != int(r) or r < 1:
        raise ValueError(f"{path}: damaged: statistics.redundancy is {r!r}, not a whole number >= 1")
    if vtpv < 0:
        raise ValueError(f"{path}: damaged: statistics.vtpv is {vtpv!r}, negative")
    test = chi_square_test(vtpv, int(r))
    _agrees(path, "statistics.sigma0_sq", float(st["sigma0_sq"]), test.sigma0_sq, f"vtpv / redundancy = {vtpv!r} / {r}")
    _agrees(path, "statistics.sigma0", float(st["sigma0"]), math.sqrt(test.sigma0_sq), "sqrt(sigma0_sq)")
    for key, expected in (("chi2_band_95", (test.lower, test.upper)),
                          ("sigma0_band_95", (math.sqrt(test.lower / r), math.sqrt(test.upper / r)))):
        band = st[key]
        if len(band) != 2:
            raise ValueError(f"{path}: damaged: statistics.{key} has {len(band)} values, not 2")
        for i, (v, e) in enumerate(zip(band, expected)):
            _agrees(path, f"statistics.{key}[{i}]", _finite(path, f"statistics.{key}[{i}]", v), e,
                    f"the chi-square distribution of {int(r)} degrees of freedom")
    robust = st.get("robust_kernel") is not None
    if st["chi2_pass"] is None and not robust:
        raise ValueError(f"{path}: inconsistent: statistics.chi2_pass is null without a robust kernel")
    if st["chi2_pass"] is not None and st["chi2_pass"] != test.passed:
        raise ValueError(f"{path}: inconsistent: statistics.chi2_pass is {str(st['chi2_pass']).lower()} but vtpv "
                         f"{vtpv!r} lies {'inside' if test.passed else 'outside'} chi2_band_95 [{test.lower!r}, "
                         f"{test.upper!r}]; the file was edited or damaged")
    for label, e in doc["estimates"].items():
        _finite(path, f"estimates.{label}.value", e["value"])
        for s in ("sigma", "sigma_scaled"):
            if e[s] is not None and _finite(path, f"estimates.{label}.{s}", e[s]) < 0:
                raise ValueError(f"{path}: damaged: estimates.{label}.{s} is negative")
    n = len(doc["parameters"])
    if "covariance_unscaled" in doc:
        _matrix(path, "covariance_unscaled", doc["covariance_unscaled"], n)
    _matrix(path, "correlation", doc["correlation"], n)
