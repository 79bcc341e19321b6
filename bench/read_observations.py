"""Benchmark: reading and validating a job with 2 million observations (prints numbers;
asserts nothing).

    python bench/read_observations.py [--rows 2000000] [--keep DIR] [--json FILE]

Writes, in a temporary folder, the orientation job of the simulated PRISM nadir scene with
its observation file replaced by one of --rows observations (one per point, spread over the
image, CCD consistent with the column) and its ground-control file by one of the same
--rows points (100 GCPs, the rest checkpoints, EPSG:31982 around the scene), then reads and
validates it through the code path of ``pbcal run``: graphs.jobs.load_job (CSV readers,
CRS transformation, checks against the sensor and the job, and the orientation's own
validation while building its Adjustment: orientation.validate_measurements, check_points). Prints the wall time of each step and the peak RSS of the process
(resource.getrusage; the file generation is streamed in chunks and stays small).

Targets (issue 11): <= 20 s and <= 2 GB for 2 million rows; the steps are linear, so the
time scales with --rows.
"""

import argparse
import json
import os
import resource
import sys
import tempfile
import time

import numpy as np


from pbcal.graphs.experiments.prism import scene_job                      # noqa: E402
from pbcal.graphs.jobs import load_job, write_orientation_job    # noqa: E402
from pbcal.scenarios.prism import simulate_prism_scene              # noqa: E402
from pbcal.scenarios.sensors import prism_camera                    # noqa: E402


def peak_rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0     # Linux: kB


def write_big_job(folder, n, seed=0, chunk=200_000):
    """The PRISM nadir job of `folder`/job.toml with n observations and n ground points."""
    job = write_orientation_job(folder, scene_job(simulate_prism_scene(0), "nadir", "K1", 1), "nadir", "big")
    g = np.genfromtxt(os.path.join(folder, "ground.csv"), delimiter=",", skip_header=1, usecols=(1, 2, 3))
    lo, hi = g.min(axis=0), g.max(axis=0)
    cam = prism_camera("nadir")
    ncol, nlin = cam.layout.n_image_columns, cam.n_lines
    rng = np.random.default_rng(seed)
    with open(os.path.join(folder, "observations.csv"), "w") as fo, open(os.path.join(folder, "ground.csv"), "w") as fg:
        fo.write("point_id,image_id,ccd,column,line,sigma_px\n")
        fg.write("point_id,x,y,z,sigma_e,sigma_n,sigma_u,role\n")
        for start in range(0, n, chunk):
            k = min(chunk, n - start)
            C = rng.uniform(0, ncol - 1, k)
            L = rng.uniform(0, nlin - 1, k)
            ccd = cam.layout.ccd_of_column(C)
            xyz = rng.uniform(lo, hi, (k, 3))
            ids = [f"P{i:07d}" for i in range(start, start + k)]
            fo.write("".join(f"{p},nadir,{c},{x:.4f},{y:.4f},1.0\n" for p, c, x, y in zip(ids, ccd, C, L)))
            fg.write("".join(f"{p},{x:.3f},{y:.3f},{z:.3f},0.5,0.5,0.5,{'GCP' if start + j < 100 else 'checkpoint'}\n"
                             for j, (p, (x, y, z)) in enumerate(zip(ids, xyz))))
    return job


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rows", type=int, default=2_000_000)
    ap.add_argument("--keep", help="write the job into this folder (kept) instead of a temporary one")
    ap.add_argument("--json", help="write the numbers to this JSON file")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or tmp
        t0 = time.perf_counter()
        path = write_big_job(folder, args.rows)
        t_gen = time.perf_counter() - t0
        sizes = {f: os.path.getsize(os.path.join(folder, f)) / 1e6 for f in ("observations.csv", "ground.csv")}
        rss0 = peak_rss_mb()
        t0 = time.perf_counter()
        loaded = load_job(path)
        t_load = total = time.perf_counter() - t0
    out = {"rows": args.rows, "generate_s": t_gen, "observations_mb": sizes["observations.csv"],
           "ground_mb": sizes["ground.csv"], "load_job_s": t_load,
           "read_and_validate_s": total, "peak_rss_mb_before": rss0, "peak_rss_mb": peak_rss_mb(),
           "n_measurements": len(loaded.job.measurements.point_ids), "n_ground": len(loaded.ground_ids)}
    print(f"{args.rows} observations ({out['observations_mb']:.0f} MB) + {args.rows} ground points "
          f"({out['ground_mb']:.0f} MB), generated in {t_gen:.1f} s")
    print(f"load_job (read, transform, validate, build the Adjustment) {total:.2f} s (target <= 20 s)")
    print(f"peak RSS {out['peak_rss_mb']:.0f} MB (before reading {rss0:.0f} MB; target <= 2048 MB)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
