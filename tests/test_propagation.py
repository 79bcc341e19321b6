"""K/J2 uniformly accelerated motion against the numerically integrated orbit (docs/models.md).

Measured (docs/models.md) for an ALOS-like orbit: over 6 s the constant-acceleration model from
the true first-line state is off by 0.32 m at the end, 0.10 m when X0 and V0 are fitted to
the arc; a free 2nd-order polynomial fits to 0.016 m. Over 105 s: 1.7 km, 0.5 km, 85 m.
"""

import numpy as np

from pbcal.factors.trajectory import KeplerTrajectory, PolynomialTrajectory
from pbcal.scenarios.orbit import alos_like_state, integrate_orbit


def fit(traj, p0, tau, X):
    """Least-squares fit of a trajectory model to positions X(tau) (Gauss-Newton)."""
    p = np.array(p0, dtype=float)
    for _ in range(10):
        Xm, J, _ = traj.evaluate(p, tau)
        A = J.reshape(-1, p.size)
        dp = np.linalg.lstsq(A, (X - Xm).reshape(-1), rcond=None)[0]
        p += dp
    return p


def errors(span, j2=True):
    arc = integrate_orbit(alos_like_state(-22.1, -51.4), 0.0, 0.0, span)
    tau = np.linspace(0.0, span, 200)
    X = arc.position(tau)
    s0 = arc.state(0.0)[0]
    kep = KeplerTrajectory(j2)
    from_truth = np.linalg.norm(kep.evaluate(s0, tau)[0] - X, axis=1)
    p = fit(kep, s0, tau, X)
    fitted = np.linalg.norm(kep.evaluate(p, tau)[0] - X, axis=1)
    poly = PolynomialTrajectory()
    q = fit(poly, poly.initial(s0[:3], s0[3:], np.zeros(3)), tau, X)
    polyfit = np.linalg.norm(poly.evaluate(q, tau)[0] - X, axis=1)
    return from_truth[-1], fitted.max(), polyfit.max()


def test_scene_6s_matches_design_figures():
    end, fitted, poly = errors(6.0)
    print(f"J2-1 over 6 s: from true state {end:.3f} m at the end, fitted X0/V0 {fitted:.3f} m, polynomial {poly:.4f} m")
    assert 0.25 < end < 0.40
    assert 0.05 < fitted < 0.15
    assert 0.005 < poly < 0.03


def test_two_body_is_worse_than_j2_from_true_state():
    k1_end, _, _ = errors(6.0, j2=False)
    j2_end, _, _ = errors(6.0, j2=True)
    print(f"K1 over 6 s from the true state: {k1_end:.3f} m (J2-1: {j2_end:.3f} m)")
    assert k1_end > j2_end


def test_triplet_105s_fails_as_design_says():
    end, fitted, poly = errors(105.0)
    print(f"J2-1 over 105 s: {end:.0f} m, fitted {fitted:.0f} m, polynomial {poly:.0f} m")
    assert 1200 < end < 2400
    assert 250 < fitted < 800
    assert 40 < poly < 150
