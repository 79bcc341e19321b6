"""Variable keys (gtsam.symbol), one letter per block type.

    T(j)  platform trajectory block of image j (Kepler/J2 state or polynomial coefficients)
    A(j)  attitude block of image j (omega, phi, kappa and its rates)
    I(c)  interior orientation block of camera c
    P(n)  ground point n (Point3, in the object frame of the job)
"""

import gtsam

TRAJECTORY_KEY, ATTITUDE_KEY, INTERIOR_KEY, POINT_KEY = "T", "A", "I", "P"


def trajectory_key(j):
    return gtsam.symbol(TRAJECTORY_KEY, j)


def attitude_key(j):
    return gtsam.symbol(ATTITUDE_KEY, j)


def interior_key(c):
    return gtsam.symbol(INTERIOR_KEY, c)


def point_key(n):
    return gtsam.symbol(POINT_KEY, n)


def key_name(key):
    s = gtsam.Symbol(key)
    return f"{chr(s.chr())}{s.index()}"
