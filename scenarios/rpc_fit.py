"""Fitting an RPC00B model (scenarios.rpc) to a rigorous ImageModel: terrain-independent,
on a grid of image points at several heights, each ratio by linear least squares then a few
Gauss-Newton refinements; and the fit error measured on an independent grid.
"""

from dataclasses import dataclass

import numpy as np

from pbcal.factors.frames import ecef_to_geodetic, geodetic_to_ecef

from .rpc import RPC, monomials

#
# Terrain-independent fit of an RPC00B model to a rigorous sensor model (ImageModel + state):
#   1. a 3-D grid: n_rows x n_cols image points (pbcal pixels, image corners included) at
#      n_heights ellipsoidal heights spanning `height_range`; ground = image_to_ground.
#   2. normalisation as RPC00B defines it, v_n = (v - OFF) / SCALE: image OFF = centre pixel
#      (vendor convention), SCALE = half the extent; lon/lat/h OFF = mid-range of the grid's
#      ground points, SCALE = half the range (|v_n| <= 1 on the grid).
#   3. per ratio t_n = (a . m) / (1 + b' . m') (m: the 20 monomials, m' without the constant
#      1; b_0 = 1 fixes the scale): the linearised equations a . m - t_n (b' . m') = t_n, solved
#      by linear least squares with a Tikhonov term ridge * |(a, b')|^2 (the numerator and
#      denominator terms are nearly collinear for a nearly linear mapping);
#   4. optional refinement: Gauss-Newton on the true residuals (a . m) / (b . m) - t_n with
#      the same Tikhonov term, `refine` steps, each kept only if it lowers the cost.
# Both directions are fitted: ground-to-image (col, row of lon, lat, h: the RPC00B model)
# and image-to-ground (lon, lat of col, row, h: the DIMAP "Direct_Model").

_RPC_FIELDS = ("lon_off", "lon_scale", "lat_off", "lat_scale", "h_off", "h_scale", "col_off", "col_scale",
               "row_off", "row_scale")


def _fit_ratio(M, t, ridge, refine):
    """Coefficients (num (20,), den (20,), den[0] = 1) of t ~ (M num) / (M den)."""
    n = M.shape[1]
    A = np.hstack([M, -t[:, None] * M[:, 1:]])
    reg = np.sqrt(ridge) * np.eye(A.shape[1])
    x = np.linalg.lstsq(np.vstack([A, reg]), np.r_[t, np.zeros(A.shape[1])], rcond=None)[0]

    def split(x):
        return x[:n], np.r_[1.0, x[n:]]

    def cost(x):
        a, b = split(x)
        return np.sum((M @ a / (M @ b) - t) ** 2) + ridge * np.sum(x * x)

    c = cost(x)
    for _ in range(int(refine)):
        a, b = split(x)
        P, B = M @ a, M @ b
        r = P / B - t
        J = np.hstack([M / B[:, None], -(P / (B * B))[:, None] * M[:, 1:]])
        dx = np.linalg.lstsq(np.vstack([J, reg]), -np.r_[r, np.sqrt(ridge) * x], rcond=None)[0]
        c_new = cost(x + dx)
        if not c_new < c:
            break
        x, c = x + dx, c_new
    num, den = split(x)
    low = np.min(np.abs(M @ den))
    if low < 0.5:
        raise ValueError(f"RPC fit: the fitted denominator comes close to zero on the grid (min |den| {low:.3g}); "
                         f"increase ridge")
    return num, den


def _wrap_lon(lon, ref):
    """Longitudes [deg] continuous around `ref` (no jump at +-180)."""
    return (np.asarray(lon, dtype=float) - ref + 180.0) % 360.0 - 180.0 + ref


def _check_fit_inputs(model, height_range, grid, least=4, what="fit"):
    h0, h1 = (float(v) for v in height_range)
    if not (np.isfinite(h0) and np.isfinite(h1) and h1 > h0):
        raise ValueError(f"RPC {what}: height_range must be (h_min, h_max) with h_max > h_min, got {height_range}")
    if len(grid) != 3 or any(int(g) < least for g in grid):
        raise ValueError(f"RPC {what}: grid must be (n_rows, n_cols, n_heights), each >= {least}, got {grid}")
    if model.camera.n_lines < 2 or model.camera.layout.n_image_columns < 2:
        raise ValueError(f"RPC {what}: the image needs at least 2 lines and 2 columns")
    return h0, h1


def _image_grid(model, n_rows, n_cols, heights, offset=0.0):
    """pbcal (C, L, h) of a regular grid (N,), shifted by `offset` cells (0.5: cell centres)."""
    nl, nc = model.camera.n_lines, model.camera.layout.n_image_columns
    L = (np.arange(n_rows) + offset) * (nl - 1) / (n_rows - 1)
    C = (np.arange(n_cols) + offset) * (nc - 1) / (n_cols - 1)
    L, C, h = np.meshgrid(L[L <= nl - 1], C[C <= nc - 1], heights, indexing="ij")
    return C.ravel(), L.ravel(), h.ravel()


def _ground(model, state, C, L, h):
    """(lon, lat) [deg] of pbcal pixels at ellipsoidal heights h through the rigorous model."""
    ccd = model.camera.layout.ccd_of_column(C)
    X = model.frame.to_ecef(model.image_to_ground(state, ccd, C, L, height=h))
    lon, lat, _ = ecef_to_geodetic(X)
    return np.asarray(lon, dtype=float), np.asarray(lat, dtype=float)


def fit_rpc(model, state, height_range, pixel_origin=0.0, grid=(21, 21, 7), ridge=1e-12, refine=3,
            source="fitted RPC"):
    """RPC00B (ground-to-image and direct image-to-ground models) fitted to an ImageModel.

    model, state: any pbcal ImageModel and its state (ECEF or local object frame);
    height_range: (h_min, h_max) ellipsoidal heights [m] the RPC must serve; pixel_origin:
    the vendor pixel convention the RPC is expressed in (vendor = pbcal + pixel_origin:
    1 for DIMAP, 0 for RPB); grid: (n_rows, n_cols, n_heights) of the fitting grid; ridge:
    Tikhonov weight in normalised units; refine: Gauss-Newton steps after the linear fit.
    A cubic in each variable needs >= 4 levels per grid axis. See the section comment above
    for the equations."""
    h0, h1 = _check_fit_inputs(model, height_range, grid)
    n_rows, n_cols, n_h = (int(g) for g in grid)
    C, L, h = _image_grid(model, n_rows, n_cols, np.linspace(h0, h1, n_h))
    lon, lat = _ground(model, state, C, L, h)
    lon = _wrap_lon(lon, lon[lon.size // 2])
    nl, nc = model.camera.n_lines, model.camera.layout.n_image_columns
    norm = dict(lon_off=(lon.max() + lon.min()) / 2, lon_scale=(lon.max() - lon.min()) / 2,
                lat_off=(lat.max() + lat.min()) / 2, lat_scale=(lat.max() - lat.min()) / 2,
                h_off=(h0 + h1) / 2, h_scale=(h1 - h0) / 2,
                col_off=(nc - 1) / 2 + pixel_origin, col_scale=(nc - 1) / 2,
                row_off=(nl - 1) / 2 + pixel_origin, row_scale=(nl - 1) / 2)
    norm["lon_off"] = float(_wrap_lon(norm["lon_off"], 0.0))
    x = (_wrap_lon(lon, norm["lon_off"]) - norm["lon_off"]) / norm["lon_scale"]
    y = (lat - norm["lat_off"]) / norm["lat_scale"]
    z = (h - norm["h_off"]) / norm["h_scale"]
    c = (C + pixel_origin - norm["col_off"]) / norm["col_scale"]
    r = (L + pixel_origin - norm["row_off"]) / norm["row_scale"]
    Mg, _ = monomials(x, y, z)
    Mi, _ = monomials(c, r, z)
    inverse = _fit_ratio(Mg, c, ridge, refine) + _fit_ratio(Mg, r, ridge, refine)
    direct = _fit_ratio(Mi, x, ridge, refine) + _fit_ratio(Mi, y, ridge, refine)
    return RPC(**{k: float(v) for k, v in norm.items()}, inverse=inverse, direct=direct,
               pixel_origin=float(pixel_origin), source=source)


@dataclass
class RPCFitError:
    """Errors [pbcal pixels] of a fitted RPC against the rigorous model on a check grid.
    inverse: RPC ground_to_image of the model's ground points minus their pixels;
    direct: the model's ground_to_image of the RPC direct model's (lon, lat) minus the
    pixels. *_max: largest |dC| or |dL|; *_rms: RMS over both components."""

    inverse_max: float
    inverse_rms: float
    direct_max: float
    direct_rms: float
    n_points: int


def rpc_fit_error(rpc, model, state, height_range, grid=(20, 20, 6)):
    """RPCFitError on a check grid independent of fit_rpc's: cell centres of a
    (n_rows, n_cols) image grid at n_heights heights inside `height_range`, off the fit's
    height levels."""
    h0, h1 = _check_fit_inputs(model, height_range, grid, least=1, what="check")
    n_rows, n_cols, n_h = (int(g) for g in grid)
    heights = h0 + (np.arange(n_h) + 0.5) * (h1 - h0) / n_h
    C, L, h = _image_grid(model, n_rows + 1, n_cols + 1, heights, offset=0.5)
    lon, lat = _ground(model, state, C, L, h)
    Ci, Li = rpc.ground_to_image(lon, lat, h)
    lon_d, lat_d = rpc.image_to_ground(C, L, h)
    _, Cd, Ld = model.ground_to_image(state, model.frame.from_ecef(geodetic_to_ecef(lon_d, lat_d, h)))
    ei = np.r_[Ci - C, Li - L]
    ed = np.r_[Cd - C, Ld - L]
    return RPCFitError(float(np.abs(ei).max()), float(np.sqrt(np.mean(ei ** 2))), float(np.abs(ed).max()),
                       float(np.sqrt(np.mean(ed ** 2))), int(C.size))


