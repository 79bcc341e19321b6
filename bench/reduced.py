"""Reduced-system benchmark: factor + solve + selected inverse of graphs.adjustment.reduced on
its sparse (CHOLMOD) and dense (LAPACK) paths.

    .venv/bin/python bench/reduced.py [--images 3000] [--unknowns 15] [--passes 15] [--dense-max 8000]
                                      [--isis S.npy] [--json out.json]

Systems:
- synthetic (`block_system`): the reduced camera system of a block of overlapping passes
  (block-10m's structure): `passes` passes of images along track, `unknowns` attitude/
  trajectory corrections per image; an image shares points with the next `along` images of
  its pass and with the 2 side + 1 images around it in the next pass (~16 neighbours), each
  shared set of points giving `unknowns` rows of the Jacobian J over the two images' columns,
  the 6 columns of their orbit arc (3 arcs a pass) and the 4 interior columns of the camera
  (3 cameras): the border (18 passes x 3 + 12 = ~300 columns), last. S = J'J + 1e-6 I.
- isis-block (`--isis`): the real S of bench/scale.py's isis-block (2,292 unknowns, saved
  from SchurSystem.reduced()), its border the orbit-arc (T) and interior (I) columns.

Timed: factor_reduced (scaling, ordering, factorisation), one solve, and the covariance
blocks that the report needs: every image's own block and the border block
(`inverse_blocks`, on the pattern: the selected inverse), on both paths (the dense path only
up to --dense-max unknowns: 8 n^2 bytes). Peak memory: the process's peak RSS after each
step (ru_maxrss; the dense path runs last).
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def block_system(n_images: int = 3000, unknowns: int = 15, passes: int = 15, along: int = 3, side: int = 2,
                 seed: int = 0) -> tuple[sp.csc_matrix, np.ndarray, list[np.ndarray]]:
    """(S (n x n, CSC), border columns, columns of each image) of the synthetic block (module
    docstring): image columns first, then the orbit-arc columns (6 per arc, 3 arcs a pass),
    then the interior columns (4 per camera, 3 cameras)."""
    rng = np.random.default_rng(seed)
    per_pass = max(n_images // passes, 1)
    n_images = per_pass * passes
    q = unknowns
    n_img = n_images * q
    arc0, int0 = n_img, n_img + passes * 3 * 6
    n = int0 + 12

    def cols(image: int) -> np.ndarray:
        return image * q + np.arange(q)

    def border_of(image: int) -> np.ndarray:
        p, i = divmod(image, per_pass)
        arc = p * 3 + min(3 * i // per_pass, 2)
        return np.concatenate([arc0 + arc * 6 + np.arange(6), int0 + (image % 3) * 4 + np.arange(4)])

    edges = []
    for p in range(passes):
        for i in range(per_pass):
            a = p * per_pass + i
            edges += [(a, p * per_pass + j) for j in range(i + 1, min(i + along + 1, per_pass))]
            if p + 1 < passes:
                edges += [(a, (p + 1) * per_pass + j) for j in range(max(i - side, 0), min(i + side + 1, per_pass))]
    rows, cidx, vals = [], [], []
    r0 = 0
    for a, b in edges:
        c = np.concatenate([cols(a), cols(b), border_of(a), border_of(b)])
        c = np.unique(c)
        rows.append(np.repeat(np.arange(r0, r0 + q), c.size))
        cidx.append(np.tile(c, q))
        vals.append(rng.standard_normal(q * c.size))
        r0 += q
    J = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cidx))), shape=(r0, n))
    S = sp.csc_matrix(J.T @ J + 1e-6 * sp.identity(n))
    scale = 10.0 ** rng.uniform(-3, 3, n)                      # unknowns of different units
    D = sp.diags(scale)
    S = sp.csc_matrix(D @ S @ D)
    return S, np.arange(arc0, n), [cols(i) for i in range(n_images)]


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def time_path(S: sp.csc_matrix | np.ndarray, border: np.ndarray, images: list[np.ndarray], dense: bool) -> dict:
    """Timings (s) and peak RSS (MB) of one path of graphs.adjustment.reduced on S."""
    from pbcal.graphs.adjustment import reduced
    keep = reduced.DENSE_MAX_N, reduced.DENSE_MIN_FILL
    reduced.DENSE_MAX_N, reduced.DENSE_MIN_FILL = (10 ** 9, 2.0) if dense else (0, 2.0)
    try:
        A = S.toarray() if dense and sp.issparse(S) else S
        rhs = np.random.default_rng(1).standard_normal(S.shape[0])
        t0 = time.perf_counter()
        F = reduced.factor_reduced(A, border)
        t1 = time.perf_counter()
        x = F.solve(rhs)
        t2 = time.perf_counter()
        blocks = F.inverse_blocks([(c, c) for c in images] + [(border, border)])
        t3 = time.perf_counter()
    finally:
        reduced.DENSE_MAX_N, reduced.DENSE_MIN_FILL = keep
    res = float(np.linalg.norm(S @ x - rhs) / np.linalg.norm(rhs))
    return dict(path="dense" if dense else "sparse", n=int(S.shape[0]), factor_s=t1 - t0, solve_s=t2 - t1,
                inverse_blocks_s=t3 - t2, total_s=t3 - t0, relative_residual=res,
                peak_rss_mb=_rss_mb(), n_blocks=len(blocks), sample=blocks[0].ravel()[:4].tolist(),
                **({"factor_nnz": int(F.chol.L().nnz)} if not dense else {}))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=3000)
    ap.add_argument("--unknowns", type=int, default=15)
    ap.add_argument("--passes", type=int, default=15)
    ap.add_argument("--dense-max", type=int, default=8000)
    ap.add_argument("--isis", type=Path, default=None, help="S of isis-block (.npy) and its keys (keys_*.npy)")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    out = []
    if a.isis is not None:
        S = np.load(a.isis)
        keys = np.load(a.isis.with_name(a.isis.name.replace("S_", "keys_")), allow_pickle=True)
        border = np.concatenate([np.arange(o, o + d) for ch, _, o, d in keys if ch in "TI"]).astype(np.int64)
        images = [np.arange(o, o + d) for ch, _, o, d in keys if ch == "A"]
        Sc = sp.csc_matrix(S)
        for dense in (False, True):
            out.append(dict(system="isis-block", nnz=int(Sc.nnz), **time_path(Sc, border, images, dense)))
            print(out[-1])
    t = time.perf_counter()
    S, border, images = block_system(a.images, a.unknowns, a.passes)
    print(f"synthetic block: {len(images)} images x {a.unknowns}, {a.passes} passes, border {border.size}, "
          f"n {S.shape[0]}, nnz {S.nnz} ({time.perf_counter() - t:.1f} s to make)")
    for dense in (False, True):
        if dense and S.shape[0] > a.dense_max:
            break
        out.append(dict(system="synthetic", images=len(images), nnz=int(S.nnz), **time_path(S, border, images, dense)))
        print(out[-1])
    if a.json is not None:
        a.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
