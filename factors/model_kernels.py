"""numba-compiled kernels of the model evaluation (factors.compiled_model drives them).

Imported only by factors.compiled_model, on the first evaluation that uses them (never at the
import of pbcal: importing this module imports numba). Each kernel is compiled on its first
call and cached on disk (numba cache=True, in NUMBA_CACHE_DIR, which compiled_model sets);
the small helpers are inlined into them (inline="always": 20 % faster than calls).
One loop iteration per observation; the arithmetic is that of the numpy functions named in
each docstring, in the same order of operations where it matters for rounding.
"""

from __future__ import annotations

import numba
import numpy as np

BEHIND_CAMERA = 1        # status bits of oa_rows
BENDING_RANGE = 2


@numba.njit(cache=True)
def arc_states(coef: np.ndarray, nodes: np.ndarray, t: np.ndarray, S: np.ndarray, STM: np.ndarray) -> None:
    """State S (N, 6) and state-transition matrix STM (N, 6, 6) at arc times t (N,) from the
    quintic Hermite pieces coef (K-1, 6, 21) of [X | Phi_X] on the node grid (K,): the
    position rows from the interpolant, the velocity rows from its time derivative
    (factors.orbit_arc._ArcSolution.interpolate with n_deriv=1, the whole STM)."""
    n_int = nodes.size - 1
    pw = np.empty(6)
    val = np.empty(21)
    dval = np.empty(21)
    for i in range(t.size):
        j = np.searchsorted(nodes, t[i], side="right") - 1
        j = min(max(j, 0), n_int - 1)
        h = nodes[j + 1] - nodes[j]
        s = (t[i] - nodes[j]) / h
        pw[0] = 1.0
        for m in range(1, 6):
            pw[m] = pw[m - 1] * s
        for c in range(21):
            v = 0.0
            for m in range(6):
                v += pw[m] * coef[j, m, c]
            val[c] = v
            dv = 0.0
            for m in range(1, 6):
                dv += pw[m - 1] * (coef[j, m, c] * m)
            dval[c] = dv / h
        for a in range(3):
            S[i, a] = val[7 * a]
            S[i, 3 + a] = dval[7 * a]
            for k in range(6):
                STM[i, a, k] = val[7 * a + 1 + k]
                STM[i, 3 + a, k] = dval[7 * a + 1 + k]


@numba.njit(cache=True, inline="always")
def _rotation_and_rates(a0: float, a1: float, a2: float, R: np.ndarray, eta: np.ndarray) -> None:
    """R = R_Z(a2) R_Y(a1) R_X(a0) into R (3, 3) (factors.orbit_attitude._rotation_zyx) and into
    eta (3, 3) its body rates, the columns vee(R^T dR/d angle) (factors.orbit_attitude._body_rates)."""
    cw, sw, cp, sp, ck, sk = np.cos(a0), np.sin(a0), np.cos(a1), np.sin(a1), np.cos(a2), np.sin(a2)
    R[0, 0], R[0, 1], R[0, 2] = ck * cp, ck * sp * sw - sk * cw, ck * sp * cw + sk * sw
    R[1, 0], R[1, 1], R[1, 2] = sk * cp, sk * sp * sw + ck * cw, sk * sp * cw - ck * sw
    R[2, 0], R[2, 1], R[2, 2] = -sp, cp * sw, cp * cw
    eta[0, 0], eta[1, 0], eta[2, 0] = 1.0, 0.0, 0.0
    eta[0, 1], eta[1, 1], eta[2, 1] = 0.0, cw, -sw
    eta[0, 2], eta[1, 2], eta[2, 2] = -sp, sw * cp, cw * cp


@numba.njit(cache=True, inline="always")
def _cross(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@numba.njit(cache=True, inline="always")
def _matmul(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out (n, m) = A (n, k) B (k, m), small matrices (no BLAS call); A may be a transposed view."""
    for a in range(A.shape[0]):
        for c in range(B.shape[1]):
            v = 0.0
            for k in range(A.shape[1]):
                v += A[a, k] * B[k, c]
            out[a, c] = v


@numba.njit(cache=True, inline="always")
def _project_rates(u: np.ndarray, P: np.ndarray, omega: np.ndarray, G: np.ndarray, out: np.ndarray) -> None:
    """out (2, k) = P ([u]x omega - G): d xy / d s of k intermediate variables s with
    camera-frame rates omega (3, k) and G = R^T dX_S/ds (3, k) (factors.sensor_model, Rates)."""
    for k in range(omega.shape[1]):
        d0 = u[1] * omega[2, k] - u[2] * omega[1, k] - G[0, k]
        d1 = u[2] * omega[0, k] - u[0] * omega[2, k] - G[1, k]
        d2 = u[0] * omega[1, k] - u[1] * omega[0, k] - G[2, k]
        out[0, k] = P[0, 0] * d0 + P[0, 2] * d2
        out[1, k] = P[1, 1] * d1 + P[1, 2] * d2


@numba.njit(cache=True)
def oa_rows(S: np.ndarray, STM: np.ndarray, tau: np.ndarray, starts: np.ndarray, p_att: np.ndarray,
            p_mount: np.ndarray, X: np.ndarray, f: float, ccd: np.ndarray, C: np.ndarray, first_column: np.ndarray,
            first_detector: np.ndarray, n_detectors: int, pixel_size: float, p_int: np.ndarray,
            p_ccd: np.ndarray, max_delta: float, cols_T: np.ndarray, cols_A: np.ndarray, cols_M: np.ndarray,
            cols_I: np.ndarray, cols_C: np.ndarray, r: np.ndarray, J_X: np.ndarray, J_T: np.ndarray,
            J_A: np.ndarray, J_M: np.ndarray, J_I: np.ndarray, J_C: np.ndarray) -> int:
    """Residuals r (N, 2) and Jacobians of the orbit-attitude platform (factors.orbit_attitude,
    exterior with `need`) with the focal-plane interior (factors.interior.InteriorModel), per
    observation i of image k of one camera, rows starts[k]:starts[k + 1] (the calibration
    paper Eq. 1-37; the parameters per image: p_att (n_img, 9), p_mount (n_img, 6), p_int
    (n_img, 10), p_ccd (n_img, n_ccd, 7)):
        state s = S[i] (X, V), d s / d p = STM[i]; orbital frame R_O and its rates theta
        (factors.orbital_frame.orbital_frame_rates); roll, pitch, yaw = polynomials in tau
        (factors.attitude.RPYPolynomialAttitude), R_P^O = R_Z R_Y R_X, body rates eta;
        R_C^P and its rates from the boresight p_mount[im, :3], lever arm d = p_mount[im, 3:];
        A = R_O R_P^O, R = A R_C^P, X_S = X + A d; u = R^T (X_point - X_S), xy = -f u_xy/u_z;
        x_c, y_c the corrected measured coordinates (InteriorModel.correct); r = xy - (x_c, y_c);
        J_X = P R^T; a block's d r/d p = P ([u]x omega - R^T dX_S/ds) ds/dp (sensor_model,
        Rates) minus the interior Jacobian, written in the columns cols_* of each block
        (J_* (N, 2, cols_*.size); an empty cols_* leaves its J_* untouched).
    Returns the status bits BEHIND_CAMERA (some u_z >= 0) and BENDING_RANGE (a CCD bending
    angle above max_delta)."""
    status = 0
    RO = np.empty((3, 3))
    RPO = np.empty((3, 3))
    RCP = np.empty((3, 3))
    A = np.empty((3, 3))
    B = np.empty((3, 3))
    Rt = np.empty((3, 3))
    eta = np.empty((3, 3))
    wM = np.empty((3, 3))
    xo = np.empty(3)
    yo = np.empty(3)
    zo = np.empty(3)
    nv = np.empty(3)
    tmp = np.empty(3)
    Ad = np.empty(3)
    Pd = np.empty(3)
    u = np.empty(3)
    P = np.zeros((2, 3))
    theta = np.zeros((3, 6))
    om6 = np.empty((3, 6))
    dX6 = np.empty((3, 6))
    Pd6 = np.empty((2, 6))
    om3 = np.empty((3, 3))
    dX3 = np.empty((3, 3))
    G6 = np.empty((3, 6))
    G3 = np.empty((3, 3))
    GM = np.empty((3, 6))
    Pd3 = np.empty((2, 3))
    omM = np.zeros((3, 6))
    dXM = np.zeros((3, 6))
    PdM = np.empty((2, 6))
    n_T = STM.shape[2]
    JT = np.empty((2, n_T))
    JA = np.empty((2, 9))
    Jg = np.zeros((2, 10))
    Jc = np.zeros((2, 7))
    length = n_detectors * pixel_size
    half = (n_detectors - 1) / 2.0
    sin_th, cos_th = np.sin(p_ccd[:, :, 3]), np.cos(p_ccd[:, :, 3])          # per image and CCD
    sin_de, cos_de = np.sin(p_ccd[:, :, 4] / 2.0), np.cos(p_ccd[:, :, 4] / 2.0)
    for im in range(starts.size - 1):                       # the parameters of image im
        pa = p_att[im]
        _rotation_and_rates(p_mount[im, 0], p_mount[im, 1], p_mount[im, 2], RCP, wM)   # wM = vee(R_C^P^T dR_C^P/db)
        d = p_mount[im, 3:6]
        lever = d[0] != 0.0 or d[1] != 0.0 or d[2] != 0.0
        if not lever:                                     # R^T dX_S/ds without a lever arm: [R^T 0], 0
            G6[:, 3:] = 0.0
            G3[:, :] = 0.0
        x0, y0, df, K1, K2, K3, P1, P2, sx, sy = (p_int[im, 0], p_int[im, 1], p_int[im, 2], p_int[im, 3],
                                                  p_int[im, 4], p_int[im, 5], p_int[im, 6], p_int[im, 7],
                                                  p_int[im, 8], p_int[im, 9])
        for i in range(starts[im], starts[im + 1]):
            Xs = S[i, 0:3]
            Vs = S[i, 3:6]
            # orbital frame and its rates theta w.r.t. (X, V)
            rX = np.sqrt(Xs[0] * Xs[0] + Xs[1] * Xs[1] + Xs[2] * Xs[2])
            irX = 1.0 / rX
            for a in range(3):
                zo[a] = Xs[a] * irX
            _cross(Xs, Vs, nv)
            rn = np.sqrt(nv[0] * nv[0] + nv[1] * nv[1] + nv[2] * nv[2])
            irn = 1.0 / rn
            for a in range(3):
                yo[a] = nv[a] * irn
            _cross(yo, zo, xo)
            for a in range(3):
                RO[a, 0], RO[a, 1], RO[a, 2] = xo[a], yo[a], zo[a]
            _cross(zo, Vs, tmp)
            for a in range(3):
                theta[0, a] = -tmp[a] * irn
                theta[1, a] = xo[a] * irX
            _cross(xo, Vs, tmp)
            for a in range(3):
                theta[2, a] = tmp[a] * irn
            _cross(xo, Xs, tmp)
            for a in range(3):
                theta[2, 3 + a] = -tmp[a] * irn
            # attitude: roll, pitch, yaw polynomials
            t = tau[i]
            t2 = t * t
            a_r = pa[0] + pa[1] * t + pa[2] * t2
            a_p = pa[3] + pa[4] * t + pa[5] * t2
            a_y = pa[6] + pa[7] * t + pa[8] * t2
            _rotation_and_rates(a_r, a_p, a_y, RPO, eta)
            _matmul(RO, RPO, A)
            _matmul(RPO, RCP, B)
            _matmul(RCP.T, A.T, Rt)                      # R^T = R_C^P^T A^T
            for a in range(3):
                Ad[a] = A[a, 0] * d[0] + A[a, 1] * d[1] + A[a, 2] * d[2]
                Pd[a] = RPO[a, 0] * d[0] + RPO[a, 1] * d[1] + RPO[a, 2] * d[2]
            # projection
            for a in range(3):
                tmp[a] = X[i, a] - (Xs[a] + Ad[a])
            for a in range(3):
                u[a] = Rt[a, 0] * tmp[0] + Rt[a, 1] * tmp[1] + Rt[a, 2] * tmp[2]
            if u[2] >= 0:
                status |= BEHIND_CAMERA
            inv = 1.0 / u[2]
            P[0, 0] = -f * inv
            P[1, 1] = -f * inv
            P[0, 2] = f * u[0] * (inv * inv)
            P[1, 2] = f * u[1] * (inv * inv)
            for c in range(3):
                J_X[i, 0, c] = P[0, 0] * Rt[0, c] + P[0, 2] * Rt[2, c]
                J_X[i, 1, c] = P[1, 1] * Rt[1, c] + P[1, 2] * Rt[2, c]
            # trajectory: s = (X, V), omega = B^T theta, dX_S/ds = [I 0] - R_O [R_P^O d]x theta
            if cols_T.size:
                _matmul(B.T, theta, om6)
                if lever:
                    for k in range(6):
                        _cross(Pd, theta[:, k], tmp)
                        for a in range(3):
                            dX6[a, k] = (1.0 if a == k else 0.0) - (RO[a, 0] * tmp[0] + RO[a, 1] * tmp[1]
                                                                    + RO[a, 2] * tmp[2])
                    _matmul(Rt, dX6, G6)
                else:
                    G6[:, :3] = Rt
                _project_rates(u, P, om6, G6, Pd6)
                _matmul(Pd6, STM[i], JT)
                for j in range(cols_T.size):
                    J_T[i, 0, j] = JT[0, cols_T[j]]
                    J_T[i, 1, j] = JT[1, cols_T[j]]
            # attitude: s = (roll, pitch, yaw), omega = R_C^P^T eta, dX_S/ds = -A [d]x eta
            if cols_A.size:
                _matmul(RCP.T, eta, om3)
                if lever:
                    for k in range(3):
                        _cross(d, eta[:, k], tmp)
                        for a in range(3):
                            dX3[a, k] = -(A[a, 0] * tmp[0] + A[a, 1] * tmp[1] + A[a, 2] * tmp[2])
                    _matmul(Rt, dX3, G3)
                _project_rates(u, P, om3, G3, Pd3)
                for k in range(3):
                    JA[0, 3 * k], JA[1, 3 * k] = Pd3[0, k], Pd3[1, k]
                    JA[0, 3 * k + 1], JA[1, 3 * k + 1] = Pd3[0, k] * t, Pd3[1, k] * t
                    JA[0, 3 * k + 2], JA[1, 3 * k + 2] = Pd3[0, k] * t2, Pd3[1, k] * t2
                for j in range(cols_A.size):
                    J_A[i, 0, j] = JA[0, cols_A[j]]
                    J_A[i, 1, j] = JA[1, cols_A[j]]
            # mounting: boresight rates, lever arm dX_S/dd = A
            if cols_M.size:
                for a in range(3):
                    for k in range(3):
                        omM[a, k] = wM[a, k]
                        dXM[a, 3 + k] = A[a, k]
                _matmul(Rt, dXM, GM)
                _project_rates(u, P, omM, GM, PdM)
                for j in range(cols_M.size):
                    J_M[i, 0, j] = PdM[0, cols_M[j]]
                    J_M[i, 1, j] = PdM[1, cols_M[j]]
            # interior (factors.interior.InteriorModel.correct, x_s = 0)
            ic = ccd[i]
            if abs(p_ccd[im, ic, 4]) > max_delta:
                status |= BENDING_RANGE
            a0, b0, py, dxi, dyi = p_ccd[im, ic, 0], p_ccd[im, ic, 1], p_ccd[im, ic, 2], p_ccd[im, ic, 5], p_ccd[im, ic, 6]
            y_s = (C[i] - first_column[ic] + first_detector[ic] - half) * pixel_size
            xb = dxi + a0 - x0
            yb = y_s + dyi + b0 - y0
            r2 = xb * xb + yb * yb
            r4 = r2 * r2
            F = K1 * r2 + K2 * r4 + K3 * (r4 * r2)
            dF = K1 + 2 * K2 * r2 + 3 * K3 * r4
            sb = sin_de[im, ic]
            ab = y_s * y_s / length - length / 4.0
            bb = (y_s * y_s) * (y_s * y_s) / (3.0 * (length * length * length)) + length / 16.0
            g = sb * ab - (sb * sb * sb) * bb
            dg_dde = 0.5 * cos_de[im, ic] * (ab - 3.0 * sb * sb * bb)
            x_c = xb * (1 - df / f + F + sx) + P1 * (r2 + 2 * xb * xb) + 2 * P2 * xb * yb + y_s * sin_th[im, ic] + g
            y_c = (yb * (1 - df / f + F + sy) + 2 * P1 * xb * yb + P2 * (r2 + 2 * yb * yb) - y_s * (1 - cos_th[im, ic])
                   - y_s * py / pixel_size)
            r[i, 0] = -f * u[0] * inv - x_c
            r[i, 1] = -f * u[1] * inv - y_c
            base = 1 - df / f + F
            dxx = base + sx + 2 * xb * xb * dF + 6 * P1 * xb + 2 * P2 * yb
            dxy = 2 * xb * yb * dF + 2 * P1 * yb + 2 * P2 * xb
            dyy = base + sy + 2 * yb * yb * dF + 2 * P1 * xb + 6 * P2 * yb
            if cols_I.size:
                Jg[0, 0], Jg[1, 0] = -dxx, -dxy
                Jg[0, 1], Jg[1, 1] = -dxy, -dyy
                Jg[0, 2], Jg[1, 2] = -xb / f, -yb / f
                Jg[0, 3], Jg[1, 3] = xb * r2, yb * r2
                Jg[0, 4], Jg[1, 4] = xb * r4, yb * r4
                Jg[0, 5], Jg[1, 5] = xb * (r4 * r2), yb * (r4 * r2)
                Jg[0, 6], Jg[1, 6] = r2 + 2 * xb * xb, 2 * xb * yb
                Jg[0, 7], Jg[1, 7] = 2 * xb * yb, r2 + 2 * yb * yb
                Jg[0, 8] = xb
                Jg[1, 9] = yb
                for j in range(cols_I.size):
                    J_I[i, 0, j] = -Jg[0, cols_I[j]]
                    J_I[i, 1, j] = -Jg[1, cols_I[j]]
            if cols_C.size:
                Jc[0, 0], Jc[1, 0] = dxx, dxy
                Jc[0, 1], Jc[1, 1] = dxy, dyy
                Jc[1, 2] = -y_s / pixel_size
                Jc[0, 3], Jc[1, 3] = y_s * cos_th[im, ic], -y_s * sin_th[im, ic]
                Jc[0, 4] = dg_dde
                Jc[0, 5], Jc[1, 5] = dxx, dxy
                Jc[0, 6], Jc[1, 6] = dxy, dyy
                for j in range(cols_C.size):
                    J_C[i, 0, j] = -Jc[0, cols_C[j]]
                    J_C[i, 1, j] = -Jc[1, cols_C[j]]
    return status
