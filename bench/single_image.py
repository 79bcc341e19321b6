"""Benchmark of the single-image orientation (prints numbers; asserts nothing).

    python bench/single_image.py [--quick] [--json FILE] [--blas-threads N]

--blas-threads N sets OPENBLAS_NUM_THREADS/OMP_NUM_THREADS before numpy is imported (on a small,
shared machine OpenBLAS threads make the tiny dense SVD of check_rank 100x slower).

1. scene simulation  simulate_prism_scene(0)                      (median of 3)
2. single solves     orient_image(scene_job(scene, view, model, 1)) for nadir K1, backward P2,
                     backward ON1 (median of 5), split into phases:
                       job          scene_job (outside orient_image)
                       build        orient_image entry -> levenberg_marquardt entry (validation,
                                    initial values, ground_to_image scene check, graph, check_rank)
                       lm           levenberg_marquardt (iterations, damped solves, ms/iteration;
                                    inside: vectorised model evaluation, GTSAM elimination,
                                    hessian_diagonal, rest = callback dispatch, damping, retract)
                       covariance   joint_covariance
                       post         residuals, chi-square, result assembly
                       checkpoints  evaluate_checkpoints
3. the experiment matrix run_experiments(seeds=[0]) (32 solves) once, seconds per orientation,
   plus the same phase split summed over the 32 solves;
4. (not with --quick) cProfile of the matrix: top 15 by cumulative and by self time, the
   shares of the main cost classes, and a one-paragraph interpretation.

Phases are timed by wrapping module/class attributes of the package inside this process only
(orientation.levenberg_marquardt, ..., ImageModel.residuals, pyproj.Transformer.transform);
the wrappers are removed for the clean matrix timing and for the profile.
"""

import os
import sys

if __name__ == "__main__" and "--blas-threads" in sys.argv:   # must precede the numpy import
    _n = sys.argv[sys.argv.index("--blas-threads") + 1]
    for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[_v] = _n

import argparse
import cProfile
import functools
import json
import pstats
import statistics
import time
from collections import defaultdict

import pyproj

import pbcal.factors.collinearity_factor as cf
import pbcal.factors.sensor_model as sm
import pbcal.graphs.adjustment.result as adjusted
import pbcal.graphs.experiments.prism as ex
import pbcal.graphs.adjustment.optimizer as opt
import pbcal.graphs.builders.orientation as ori
import pbcal.graphs.adjustment.solve as solve_module
import pbcal.scenarios.prism_conditions as pc
from pbcal.scenarios.prism import simulate_prism_scene

CASES = (("nadir", "K1", 1), ("backward", "P2", 1), ("backward", "ON1", 1))
PHASES = ("job", "build", "lm", "covariance", "post", "checkpoints")


# --------------------------------------------------------------------------- recorder
class Recorder:
    """Accumulates wall time per (phase, name) through wrappers installed on the package."""

    def __init__(self):
        self._saved = []
        self.reset()

    def reset(self):
        self.t = defaultdict(float)
        self.n = defaultdict(int)
        self.phase = "outside"
        self._mark = {}

    # -- wrappers
    def _phase(self, name, fn, after=None):
        rec = self

        @functools.wraps(fn)
        def wrapper(*a, **k):
            prev, rec.phase = rec.phase, name
            t0 = time.perf_counter()
            if name == "checkpoints" and "cov_exit" in rec._mark:
                rec.t["post"] += t0 - rec._mark.pop("cov_exit")
            if name == "lm":
                rec.t["build"] += t0 - rec._mark.pop("orient_entry", t0)
            try:
                out = fn(*a, **k)
            finally:
                t1 = time.perf_counter()
                rec.t[name] += t1 - t0
                rec.n[name] += 1
                rec.phase = after or prev
                if name == "covariance":
                    rec._mark["cov_exit"] = t1
            if name == "lm":
                rec.n["lm_iterations"] += len(out.iterations)
                rec.n["lm_solves"] += sum(i.inner for i in out.iterations)
            return out
        return wrapper

    def _orient(self, fn):
        rec = self

        @functools.wraps(fn)
        def wrapper(*a, **k):
            prev, rec.phase = rec.phase, "build"
            t0 = time.perf_counter()
            rec._mark["orient_entry"] = t0
            try:
                return fn(*a, **k)
            finally:
                t1 = time.perf_counter()
                if "cov_exit" in rec._mark:      # no checkpoints: the rest is post
                    rec.t["post"] += t1 - rec._mark.pop("cov_exit")
                rec.t["orient"] += t1 - t0
                rec.n["orient"] += 1
                rec.phase = prev
        return wrapper

    def _inner(self, name, fn, count_only=False):
        rec = self

        @functools.wraps(fn)
        def wrapper(*a, **k):
            rec.n[(rec.phase, name)] += 1
            if count_only:
                return fn(*a, **k)
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                rec.t[(rec.phase, name)] += time.perf_counter() - t0
        return wrapper

    def _set(self, owner, attr, new):
        self._saved.append((owner, attr, owner.__dict__[attr]))
        setattr(owner, attr, new)

    def install(self):
        s = self._set
        s(solve_module, "levenberg_marquardt", self._phase("lm", solve_module.levenberg_marquardt, after="post"))
        s(opt.GraphSystem, "covariance", self._phase("covariance", opt.GraphSystem.__dict__["covariance"],
                                                     after="post"))
        s(solve_module, "check_rank", self._phase("check_rank", solve_module.check_rank))
        s(adjusted, "evaluate_checkpoints", self._phase("checkpoints", adjusted.evaluate_checkpoints, after="post"))
        orient = self._orient(ori.orient_image)
        s(ori, "orient_image", orient)
        s(ex, "orient_image", orient)
        s(pc, "simulate_prism_scene", self._phase("simulation", pc.simulate_prism_scene))
        s(opt, "_solve", self._inner("elimination", opt._solve))
        s(opt, "hessian_diagonal", self._inner("hessian_diagonal", opt.hessian_diagonal))
        M = sm.ImageModel
        s(M, "residuals", self._inner("model_residuals", M.__dict__["residuals"]))
        s(M, "ground_to_image", self._inner("ground_to_image", M.__dict__["ground_to_image"]))
        s(M, "_line_rate", self._inner("g2i_newton_step", M.__dict__["_line_rate"], True))     # once per Newton step
        s(M, "image_to_ground", self._inner("image_to_ground", M.__dict__["image_to_ground"]))
        s(cf.ImageObservations, "evaluate",
          self._inner("callback", cf.ImageObservations.__dict__["evaluate"], True))
        T = pyproj.Transformer
        s(T, "transform", self._inner("pyproj_transform", T.__dict__["transform"]))
        s(T, "from_pipeline", staticmethod(self._inner("pyproj_new_transformer", T.from_pipeline)))

    def uninstall(self):
        while self._saved:
            owner, attr, old = self._saved.pop()
            setattr(owner, attr, old)

    def inner(self, phase, name):
        return self.t.get((phase, name), 0.0), self.n.get((phase, name), 0)

    def inner_all(self, name):
        keys = [k for k in list(self.t) + list(self.n) if isinstance(k, tuple) and k[1] == name]
        keys = set(keys)
        return sum(self.t.get(k, 0.0) for k in keys), sum(self.n.get(k, 0) for k in keys)


# --------------------------------------------------------------------------- figures
def median(xs):
    return float(statistics.median(xs))


def time_simulation(repeat=3):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        scene = simulate_prism_scene(0)
        ts.append(time.perf_counter() - t0)
    return scene, {"median_s": median(ts), "runs_s": ts}


def phase_figures(rec, t_job):
    """Figures of one (or many summed) orientation(s) from the recorder."""
    lm = rec.t["lm"]
    f = {
        "total_s": t_job + rec.t["orient"],
        "job_s": t_job,
        "build_s": rec.t["build"],
        "check_rank_s": rec.t["check_rank"],
        "lm_s": lm,
        "covariance_s": rec.t["covariance"],
        "post_s": rec.t["post"],
        "checkpoints_s": rec.t["checkpoints"],
        "lm_iterations": rec.n["lm_iterations"],
        "lm_solves": rec.n["lm_solves"],
    }
    f["other_s"] = rec.t["orient"] - sum(f[k] for k in ("build_s", "lm_s", "covariance_s", "post_s", "checkpoints_s"))
    f["lm_ms_per_iteration"] = 1e3 * lm / max(1, f["lm_iterations"])
    f["lm_ms_per_solve"] = 1e3 * lm / max(1, f["lm_solves"])
    for name in ("model_residuals", "elimination", "hessian_diagonal"):
        t, n = rec.inner("lm", name)
        f[f"lm_{name}_s"], f[f"lm_{name}_calls"] = t, n
    f["lm_rest_s"] = lm - f["lm_model_residuals_s"] - f["lm_elimination_s"] - f["lm_hessian_diagonal_s"]
    f["lm_callbacks"] = rec.inner("lm", "callback")[1]
    f["g2i_s"], f["g2i_calls"] = rec.inner_all("ground_to_image")
    f["g2i_newton_steps"] = rec.inner_all("g2i_newton_step")[1]
    f["checkpoints_image_to_ground_s"], f["checkpoints_image_to_ground_calls"] = rec.inner("checkpoints", "image_to_ground")
    f["pyproj_transform_s"], f["pyproj_transform_calls"] = rec.inner_all("pyproj_transform")
    f["pyproj_new_transformer_s"], f["pyproj_new_transformer_calls"] = rec.inner_all("pyproj_new_transformer")
    f["callbacks_total"] = rec.inner_all("callback")[1]
    return f


def time_case(rec, scene, case, repeat=5):
    runs, result = [], None
    for _ in range(repeat):
        rec.reset()
        t0 = time.perf_counter()
        job = ex.scene_job(scene, *case)
        t_job = time.perf_counter() - t0
        result = ori.orient_image(job)          # the wrapped one
        runs.append(phase_figures(rec, t_job))
    out = {k: (median([r[k] for r in runs]) if isinstance(runs[0][k], float) else runs[0][k]) for k in runs[0]}
    out["total_runs_s"] = [r["total_s"] for r in runs]
    out["n_obs"] = result.n_obs
    out["n_parameters"] = len(result.parameter_names)
    out["condition"] = result.condition
    out["converged"] = result.converged
    return out


def time_matrix(rec):
    """(clean seconds, phase figures summed over the 32 solves)."""
    t0 = time.perf_counter()
    rows = ex.run_experiments(seeds=[0])
    clean = time.perf_counter() - t0
    rec.reset()
    rec.install()
    try:
        t0 = time.perf_counter()
        ex.run_experiments(seeds=[0])
        instrumented = time.perf_counter() - t0
    finally:
        rec.uninstall()
    f = phase_figures(rec, 0.0)
    f["simulation_s"] = rec.t["simulation"]
    f["instrumented_total_s"] = instrumented
    iters = {(r["view"], r["distribution"], r["model"]): r["iterations"] for r in rows}
    return rows, clean, f, iters


# --------------------------------------------------------------------------- profile
def _short(func):
    file, line, name = func
    if file == "~":
        return name
    for root in (os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "site-packages"):
        i = file.find(root)
        if i >= 0:
            file = file[i + len(root):].lstrip("/")
            break
    return f"{file}:{line}({name})"


def _top(stats, key, n=15):
    idx = {"cumulative": 3, "tottime": 2}[key]
    items = sorted(stats.stats.items(), key=lambda kv: kv[1][idx], reverse=True)[:n]
    return [dict(function=_short(f), ncalls=v[1], tottime_s=v[2], cumtime_s=v[3]) for f, v in items]


def _match(stats, file_part, name):
    out = [(f, v) for f, v in stats.stats.items() if file_part in f[0] and f[2] == name]
    return out


def _cum(stats, file_part, name):
    return sum(v[3] for _, v in _match(stats, file_part, name))


def _tot(stats, file_part, name):
    return sum(v[2] for _, v in _match(stats, file_part, name))


def _calls(stats, file_part, name):
    return sum(v[1] for _, v in _match(stats, file_part, name))


def profile_matrix():
    ex.run_experiments(seeds=[0])               # warm
    pr = cProfile.Profile()
    pr.enable()
    ex.run_experiments(seeds=[0])
    pr.disable()
    st = pstats.Stats(pr)
    total = _cum(st, "experiments.py", "run_experiments")
    g = lambda name: _cum(st, "~", name)                      # noqa: E731  builtins (gtsam, numpy C)
    shares = {
        "total_s": total,
        "simulation_s": _cum(st, "prism.py", "simulate_prism_scene"),
        "lm_s": _cum(st, "optimizer.py", "levenberg_marquardt"),
        "lm_self_s": _tot(st, "optimizer.py", "levenberg_marquardt"),
        # vectorised model (numpy): these entry points never call one another (the Newton
        # steps of ground-to-image evaluate the exterior, residual and line rate themselves)
        "model_numpy_s": (_cum(st, "sensor_model.py", "residuals") + _cum(st, "sensor_model.py", "predicted_line_rate")
                          + _cum(st, "sensor_model.py", "_newton_fixed_ccd")
                          + _cum(st, "sensor_model.py", "image_to_ground")),
        "model_residuals_calls": _calls(st, "sensor_model.py", "residuals"),
        "rotation_s": _cum(st, "rotation.py", "rotation_zyx_with_derivatives"),
        "rotation_calls": _calls(st, "rotation.py", "rotation_zyx_with_derivatives"),
        "trajectory_eval_s": _cum(st, "trajectory.py", "evaluate"),
        "np_stack_s": _cum(st, "shape_base.py", "stack"),
        "np_stack_calls": _calls(st, "shape_base.py", "stack"),
        # per-observation callbacks: the Python closures + ImageObservations.evaluate (self time)
        "callback_python_self_s": _tot(st, "collinearity_factor.py", "error") + _tot(st, "collinearity_factor.py", "evaluate"),
        "callback_calls": _calls(st, "collinearity_factor.py", "error"),
        # GTSAM graph traversal around the callbacks (self time of the C++ entry points)
        "gtsam_error_linearize_self_s": (_tot(st, "~", "<built-in method gtsam.gtsam.error>")
                                         + _tot(st, "~", "<built-in method gtsam.gtsam.linearize>")),
        "gtsam_error_calls": _calls(st, "~", "<built-in method gtsam.gtsam.error>"),
        "gtsam_linearize_calls": _calls(st, "~", "<built-in method gtsam.gtsam.linearize>"),
        "gtsam_elimination_s": g("<built-in method gtsam.gtsam.eliminateMultifrontal>"),
        "gtsam_elimination_calls": _calls(st, "~", "<built-in method gtsam.gtsam.eliminateMultifrontal>"),
        "gtsam_marginal_s": g("<built-in method gtsam.gtsam.jointMarginalCovariance>"),
        "hessian_diagonal_s": _cum(st, "optimizer.py", "hessian_diagonal"),
        # damping rows of the LM loop: np.clip / np.diag per key and solve, noise model per factor
        "damping_numpy_s": _cum(st, "fromnumeric.py", "clip") + _cum(st, "_twodim_base_impl.py", "diag"),
        "damping_noise_s": _cum(st, "~", "<built-in method gtsam.gtsam.noiseModel.Create>"),
        "damping_factors": _calls(st, "~", "<built-in method gtsam.gtsam.noiseModel.Create>"),
        "check_rank_s": _cum(st, "estimability.py", "check_rank"),
        "checkpoints_s": _cum(st, "orientation.py", "evaluate_checkpoints"),
        "ground_to_image_s": _cum(st, "sensor_model.py", "ground_to_image"),
        "pyproj_transform_s": _cum(st, "pyproj/transformer.py", "transform"),
        "pyproj_transform_calls": _calls(st, "pyproj/transformer.py", "transform"),
        "pyproj_from_pipeline_s": _cum(st, "pyproj/transformer.py", "from_pipeline"),
        "pyproj_from_pipeline_calls": _calls(st, "pyproj/transformer.py", "from_pipeline"),
    }
    return st, shares, _top(st, "cumulative"), _top(st, "tottime")


# --------------------------------------------------------------------------- printing
def ms(x):
    return f"{1e3 * x:8.1f} ms"


def print_case(name, f):
    print(f"\n[2] orient_image {name}: total {ms(f['total_s'])} (median of {len(f['total_runs_s'])}; "
          f"runs {', '.join(f'{1e3 * t:.1f}' for t in f['total_runs_s'])} ms)")
    print(f"    {f['n_obs']} obs, {f['n_parameters']} image parameters, condition {f['condition']:.3g}, "
          f"converged {f['converged']}")
    print(f"    job (scene_job)   {ms(f['job_s'])}")
    print(f"    build             {ms(f['build_s'])}   of which check_rank {ms(f['check_rank_s'])}, "
          f"ground_to_image {ms(f['g2i_s'])} ({f['g2i_calls']} call(s), {f['g2i_newton_steps']} Newton steps)")
    print(f"    LM loop           {ms(f['lm_s'])}   {f['lm_iterations']} iterations, {f['lm_solves']} damped solves, "
          f"{f['lm_ms_per_iteration']:.2f} ms/iteration, {f['lm_ms_per_solve']:.2f} ms/solve")
    print(f"      model eval      {ms(f['lm_model_residuals_s'])}   ({f['lm_model_residuals_calls']} vectorised evaluations, "
          f"{f['lm_callbacks']} factor callbacks)")
    print(f"      elimination     {ms(f['lm_elimination_s'])}   ({f['lm_elimination_calls']} QR multifrontal + optimize)")
    print(f"      hessian_diag    {ms(f['lm_hessian_diagonal_s'])}")
    print(f"      rest            {ms(f['lm_rest_s'])}   (callback dispatch, damping factors, clone, retract)")
    print(f"    covariance        {ms(f['covariance_s'])}")
    print(f"    post              {ms(f['post_s'])}")
    print(f"    checkpoints       {ms(f['checkpoints_s'])}   ({f['checkpoints_image_to_ground_calls']} image_to_ground "
          f"calls, {ms(f['checkpoints_image_to_ground_s']).strip()})")
    print(f"    pyproj            {ms(f['pyproj_transform_s'])}   ({f['pyproj_transform_calls']} transforms, "
          f"{f['pyproj_new_transformer_calls']} new Transformer(s) {ms(f['pyproj_new_transformer_s']).strip()})")


def print_matrix(clean, f, iters):
    print(f"\n[3] run_experiments(seeds=[0]): {clean:.3f} s for 32 orientations = {clean / 32 * 1e3:.1f} ms/orientation "
          f"({(clean - f['simulation_s']) / 32 * 1e3:.1f} ms without the scene simulation)")
    t = f["instrumented_total_s"]
    print(f"    phase split (instrumented run, {t:.3f} s, sums over the 32 solves):")
    for k in ("simulation_s", "build_s", "check_rank_s", "lm_s", "covariance_s", "post_s", "checkpoints_s"):
        label = "  check_rank" if k == "check_rank_s" else k[:-2]
        print(f"      {label:<16}{f[k]:7.3f} s  {100 * f[k] / t:5.1f} %" + ("  (part of build)" if k == "check_rank_s" else ""))
    print(f"      LM: {f['lm_iterations']} iterations, {f['lm_solves']} damped solves, "
          f"{f['lm_ms_per_iteration']:.2f} ms/iteration, {f['lm_ms_per_solve']:.2f} ms/solve; "
          f"model eval {f['lm_model_residuals_s']:.3f} s ({f['lm_model_residuals_calls']}), "
          f"elimination {f['lm_elimination_s']:.3f} s ({f['lm_elimination_calls']}), "
          f"hessian_diag {f['lm_hessian_diagonal_s']:.3f} s, rest {f['lm_rest_s']:.3f} s; "
          f"{f['callbacks_total']} factor callbacks in all")
    print(f"      ground_to_image {f['g2i_s']:.3f} s ({f['g2i_calls']} calls, {f['g2i_newton_steps']} Newton steps); "
          f"checkpoint image_to_ground {f['checkpoints_image_to_ground_s']:.3f} s ({f['checkpoints_image_to_ground_calls']} calls); "
          f"pyproj {f['pyproj_transform_s']:.3f} s ({f['pyproj_transform_calls']} transforms, "
          f"{f['pyproj_new_transformer_calls']} new Transformers {f['pyproj_new_transformer_s'] * 1e3:.1f} ms)")
    by_model = defaultdict(list)
    for (view, d, model), it in sorted(iters.items()):
        by_model[model].append(it)
    print("      LM iterations per model (backward d1, d2, nadir d1, d2): "
          + "; ".join(f"{m} {'/'.join(map(str, v))}" for m, v in by_model.items()))


def print_top(title, rows):
    print(f"\n[4] top 15 by {title}")
    print(f"    {'ncalls':>8} {'tottime':>8} {'cumtime':>8}  function")
    for r in rows:
        print(f"    {r['ncalls']:8d} {r['tottime_s']:8.3f} {r['cumtime_s']:8.3f}  {r['function']}")


def interpretation(s, mf):
    T = s["total_s"]
    p = lambda x: f"{100 * x / T:.0f} %"            # noqa: E731
    callbacks = s["callback_python_self_s"] + s["gtsam_error_linearize_self_s"]
    lm_own = s["lm_self_s"] + s["hessian_diagonal_s"] + s["damping_numpy_s"] + s["damping_noise_s"]
    parts = sorted([("vectorised numpy model evaluation", s["model_numpy_s"]),
                    ("per-observation callback dispatch", callbacks),
                    ("GTSAM elimination", s["gtsam_elimination_s"] + s["gtsam_marginal_s"]),
                    ("dense SVD of check_rank", s["check_rank_s"]),
                    ("LM loop's own Python", lm_own),
                    ("scene simulation", s["simulation_s"]),
                    ("pyproj", s["pyproj_transform_s"] + s["pyproj_from_pipeline_s"])],
                   key=lambda kv: -kv[1])
    n_eval = max(1, s["model_residuals_calls"])
    svd_ms = 1e3 * s["check_rank_s"] / 32
    svd_note = (f"check_rank's dense SVD of a ~70 x 52 Jacobian takes {svd_ms:.1f} ms per solve: with more than one "
                f"OpenBLAS thread on a small loaded machine this tiny LAPACK call is ~100x slower than single-threaded "
                f"(and the spinning BLAS threads slow the rest too); run with OPENBLAS_NUM_THREADS=1 "
                f"(--blas-threads 1). ") if svd_ms > 5 else ""
    n_damp = max(1, s["damping_factors"])
    return (
        f"Of the profiled matrix ({T:.2f} s under cProfile, 32 solves + 1 simulation) the LM loop takes "
        f"{p(s['lm_s'])}. Cost classes: " + ", ".join(f"{n} {p(v)}" for n, v in parts) + ". " + svd_note +
        f"The vectorised model ({s['model_residuals_calls']} ImageModel.residuals evaluations, "
        f"{1e3 * s['model_numpy_s'] / n_eval:.2f} ms each incl. ground_to_image/image_to_ground) is dominated by "
        f"fixed per-call numpy overhead on tiny arrays (9-14 observations per graph), not by arithmetic: "
        f"rotation_zyx_with_derivatives alone is {p(s['rotation_s'])} ({s['rotation_calls']} calls, "
        f"{1e3 * s['rotation_s'] / max(1, s['rotation_calls']):.2f} ms each; it builds its 6 elementary matrices "
        f"from 25 nested np.stack calls: {s['np_stack_calls']} np.stack calls, {p(s['np_stack_s'])} in all); the "
        f"trajectory evaluation (gravity, J2 gradient) adds {p(s['trajectory_eval_s'])}. "
        f"The CustomFactor callbacks ({s['callback_calls']}) are cheap: {p(s['callback_python_self_s'])} in the "
        f"Python closures plus {p(s['gtsam_error_linearize_self_s'])} of GTSAM graph.error/linearize self time; the "
        f"per-Values batch cache works (one vectorised evaluation per graph.error; linearize hits the cache). "
        f"GTSAM QR elimination ({s['gtsam_elimination_calls']} calls) is {p(s['gtsam_elimination_s'])}. The LM "
        f"loop's own Python ({p(lm_own)}) is mostly the damping: one JacobianFactor per key per damped solve "
        f"({s['damping_factors']} factors for {mf['lm_solves']} solves), each with its own np.clip/np.sqrt/np.diag "
        f"(~{1e6 * lm_own / n_damp:.0f} us per damping factor). pyproj is negligible ({p(s['pyproj_transform_s'])}, "
        f"{s['pyproj_transform_calls']} transforms; {s['pyproj_from_pipeline_calls']} Transformer constructions "
        f"{1e3 * s['pyproj_from_pipeline_s']:.1f} ms in all). Outside the loop, evaluate_checkpoints "
        f"({p(s['checkpoints_s'])}) calls image_to_ground once per checkpoint ({mf['checkpoints_image_to_ground_calls']} "
        f"calls for 32 solves) and the ground_to_image scene check ({p(s['ground_to_image_s'])}, "
        f"{mf['g2i_newton_steps']} Newton steps in {mf['g2i_calls']} calls) pays a full model evaluation per Newton "
        f"step. Overall the time scales with the number of damped solves ({mf['lm_solves']} for "
        f"{mf['lm_iterations']} iterations): the ECEF models K1/K2/J2-1/J2-2 need 27-79 iterations at about two "
        f"solves each, the local models ON/P 4-20.")


# --------------------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    ap.add_argument("--quick", action="store_true", help="skip the cProfile of the matrix")
    ap.add_argument("--blas-threads", metavar="N", help="BLAS threads (set before numpy is imported)")
    args = ap.parse_args(argv)

    env = {v: os.environ.get(v) for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    out = {"python": sys.version.split()[0], "cpus": os.cpu_count(), "loadavg_start": os.getloadavg(), "env": env}
    print(f"[0] python {out['python']}, {out['cpus']} CPU(s), load average {', '.join(f'{x:.2f}' for x in os.getloadavg())}, "
          + ", ".join(f"{k}={v}" for k, v in env.items()))
    scene, out["simulation"] = time_simulation(3)
    print(f"[1] simulate_prism_scene(0): {ms(out['simulation']['median_s'])} (median of 3; runs "
          f"{', '.join(f'{1e3 * t:.1f}' for t in out['simulation']['runs_s'])} ms)")

    rec = Recorder()
    ori.orient_image(ex.scene_job(scene, *CASES[0]))          # warm up (imports, caches)
    rec.install()
    out["single"] = {}
    try:
        for case in CASES:
            name = f"{case[0]} {case[1]} d{case[2]}"
            out["single"][name] = f = time_case(rec, scene, case, 5)
            print_case(name, f)
    finally:
        rec.uninstall()

    rows, clean, mf, iters = time_matrix(rec)
    out["matrix"] = {"seconds": clean, "orientations": len(rows), "seconds_per_orientation": clean / len(rows),
                     "seconds_per_orientation_without_simulation": (clean - mf["simulation_s"]) / len(rows),
                     "phases_instrumented": mf,
                     "iterations": {f"{v} d{d} {m}": it for (v, d, m), it in iters.items()}}
    print_matrix(clean, mf, iters)

    if not args.quick:
        _, shares, top_cum, top_tot = profile_matrix()
        print_top("cumulative time (profiled matrix)", top_cum)
        print_top("self time (profiled matrix)", top_tot)
        text = interpretation(shares, mf)
        print("\n[5] interpretation\n" + text)
        out["profile"] = {"shares": shares, "top_cumulative": top_cum, "top_tottime": top_tot,
                          "interpretation": text}

    out["loadavg_end"] = os.getloadavg()
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2, default=float)
        print(f"\nwrote {args.json}")


if __name__ == "__main__":
    main()
