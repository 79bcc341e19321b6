"""Parameter significance and the datum in results.json and the reports.

results.json, per estimate (SI, like the value): ``prior_value`` and ``prior_sigma`` (the job's
a-priori value and sigma of a weighted parameter; null for a free or fixed one), ``t`` and
``significant`` (graphs.adjustment.significance: t = estimate / sigma for a free parameter,
(estimate - prior_value) / sigma for a weighted one, sigma the scaled sigma, against Student's
t(1 - alpha / 2; redundancy); null for a fixed one or without a finite sigma) and ``fixed_by``
("datum" for a parameter a datum rule fixes, graphs.builders.calibration_design.datum_parameters;
"job" for any other fixed parameter: the job file or the sensor's defaults; null for an
estimated one). Top level: ``significance`` (alpha, degrees of freedom, critical value, the
statistic and sigma used, the parameters that are not significant), ``datum`` (the datum
parameters with the rule that fixes them, the parameters fixed by the job, the GCP count) and
``correlation_threshold`` (the job's |rho| limit of ``correlations_above_threshold``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from ..adjustment.significance import parameter_tests
from ..builders.calibration_design import datum_parameters
from ..adjustment.units import sigma_text, value_text

if TYPE_CHECKING:
    from ..adjustment.problem import Adjustment
    from ..adjustment.result import AdjustmentResult

STATISTIC = ("free: t = estimate / sigma (H0: zero); weighted: t = (estimate - prior_value) / sigma (H0: the "
             "a-priori value); sigma: the scaled sigma (a-posteriori sigma0 x unscaled sigma); Student's t with "
             "the redundancy as degrees of freedom, two-sided")
FLAG_ADVICE = {"free": "drop them from the model (fix them at their nominal value)",
               "weighted": "fixing them at their a-priori value changes the solution by less than their sigma"}
NOT_SIGNIFICANT_ADVICE = {"free": "drop it from the model (fix it at its nominal value)",
                          "weighted": "fix it at its a-priori value (the data do not move it beyond its sigma)"}
LISTED_MAX = 20


def significance_entries(result: AdjustmentResult, adj: Adjustment,
                         estimates: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Add prior_value, prior_sigma, t, significant and fixed_by to every entry of `estimates`
    (units.display_estimates of `result`) and return the top-level significance, datum and
    correlation_threshold entries (module docstring)."""
    tests = parameter_tests(result.prior_blocks, {k: v for k, (v, _) in result.estimates().items()},
                            result.sigmas(scaled=True), result.redundancy)
    datum = datum_parameters((result.block_ids[label], block) for label, block in result.prior_blocks.items())
    for k, e in estimates.items():
        p = tests.tests.get(k)
        fixed = e["mode"] == "fixed"
        e.update(prior_value=None if p is None else p.prior_value, prior_sigma=None if p is None else p.prior_sigma,
                 t=None if p is None else p.t, significant=None if p is None else p.significant,
                 fixed_by=("datum" if k in datum else "job") if fixed else None)
    return {"significance": {"alpha": tests.alpha, "dof": tests.dof, "t_critical": tests.critical,
                             "statistic": STATISTIC, "not_significant": tests.not_significant()},
            "datum": {"parameters": datum,
                      "fixed_by_job": [k for k, e in estimates.items() if e["fixed_by"] == "job"],
                      "n_gcp": len(adj.gcp_ids)},
            "correlation_threshold": adj.correlation_threshold}


def significance_flags(doc: Mapping[str, Any]) -> list[str]:
    """The flag of the parameters that are not significant, with what to do."""
    sig = doc.get("significance") or {}
    names = sig.get("not_significant") or []
    modes = {k: e["mode"] for k, e in doc["estimates"].items()}
    out = []
    for mode, words in (("free", "free parameter(s) not significant"),
                        ("weighted", "weighted parameter(s) not moved significantly from their a-priori value")):
        these = [k for k in names if modes[k] == mode]
        if these:
            more = f" and {len(these) - LISTED_MAX} more" if len(these) > LISTED_MAX else ""
            out.append(f"{len(these)} {words} (|t| <= {sig['t_critical']:.3f}, alpha {sig['alpha']:g}): "
                       f"{', '.join(these[:LISTED_MAX])}{more}; {FLAG_ADVICE[mode]}")
    return out


def prior_cells(e: Mapping[str, Any]) -> dict[str, str]:
    """The prior, prior sigma, t and significant cells of an estimate's row in the parameter
    table, in its display unit ("" where the estimate has none: a free parameter has no prior)."""
    d, x0, s0, t = e["display"], e.get("prior_value"), e.get("prior_sigma"), e.get("t")
    flag = e.get("significant")
    return {"prior": "" if x0 is None else f"{value_text(x0 * d['factor'], None if s0 is None else s0 * d['factor'])} "
                                            f"{d['unit']}",
            "prior sigma": "" if s0 is None else f"{sigma_text(s0 * d['sigma_factor'])} {d['sigma_unit']}",
            "t": "" if t is None else f"{t:.2f}", "significant": "" if flag is None else "yes" if flag else "NO"}


def significance_section(doc: Mapping[str, Any]) -> str:
    """The report's words on the parameter tests and the datum (markdown)."""
    sig, est = doc.get("significance"), doc["estimates"]
    if sig is None:
        return "Not in this result folder (written by an earlier pbcal version).\n"
    crit = "n/a (no redundancy)" if sig["t_critical"] is None else f"{sig['t_critical']:.3f}"
    out = [f"Test of each estimated parameter, {sig['statistic']}: significant when |t| > t({1 - sig['alpha'] / 2:g}; "
           f"{sig['dof']}) = {crit} (Student). Fixing a parameter that is not significant at zero (free) or at "
           "its a-priori value (weighted) moves it by less than the critical value times its sigma.\n"]
    names = sorted(sig["not_significant"], key=lambda k: est[k]["mode"] != "free")     # the free ones first
    out += [f"- {k} ({est[k]['mode']}): t {est[k]['t']:+.2f}; {NOT_SIGNIFICANT_ADVICE[est[k]['mode']]}."
            for k in names[:LISTED_MAX]]
    if len(names) > LISTED_MAX:
        out.append(f"- and {len(names) - LISTED_MAX} more (results.json, significance.not_significant).")
    if not names:
        out.append("Every estimated parameter is significant.")
    pairs = doc.get("correlations_above_threshold") or []
    if pairs:
        thr = doc.get("correlation_threshold")
        out.append(f"\n{len(pairs)} pair(s) of parameters with |rho| > {thr:g} are not separable by this geometry: "
                   "what to do in Correlations below.")
    out += ["", _datum_words(doc["datum"]) if doc.get("datum") else ""]
    return "\n".join(out) + "\n"


def _datum_words(datum: Mapping[str, Any]) -> str:
    """The datum paragraph: the datum parameters by rule, the parameters fixed by the job, the GCPs."""
    by_rule: dict[str, list[str]] = {}
    for k, why in datum["parameters"].items():
        by_rule.setdefault(why, []).append(k)
    words = ["Datum: " + ("; ".join(f"{', '.join(ks)} fixed as the {why}" for why, ks in by_rule.items())
                          if by_rule else "no camera parameter is fixed by a datum rule")
             + f"; the object-space datum is given by the {datum['n_gcp']} GCP(s) (weighted surveyed coordinates)"
             + " and the priors of the weighted parameters."]
    job = datum["fixed_by_job"]
    if job:
        words.append(f"Fixed by the job (its file or the sensor's defaults), not by a datum rule: {len(job)} "
                     f"parameter(s), " + ", ".join(job[:LISTED_MAX])
                     + (f" and {len(job) - LISTED_MAX} more" if len(job) > LISTED_MAX else "") + " (results.json).")
    return " ".join(words)
