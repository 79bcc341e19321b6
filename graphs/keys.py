"""Variable keys (gtsam.symbol), one letter per block type.

    T(j)  platform trajectory block of image j (Kepler/J2 state or polynomial coefficients)
    A(j)  attitude block of image j (omega, phi, kappa and its rates)
    I(c)  interior orientation block of camera c
    C(i)  per-CCD interior block of CCD i (camera c: index c * 100 + i)
    M(c)  mounting block (boresight, lever arm) of camera c
    D(j)  line-time offset of image j (real-geometry adjustment)
    P(n)  ground point n (Point3, in the object frame of the job)
"""

import gtsam

TRAJECTORY_KEY, ATTITUDE_KEY, INTERIOR_KEY, CCD_KEY, MOUNTING_KEY, POINT_KEY = "T", "A", "I", "C", "M", "P"
TIME_OFFSET_KEY = "D"


def trajectory_key(j):
    return gtsam.symbol(TRAJECTORY_KEY, j)


def attitude_key(j):
    return gtsam.symbol(ATTITUDE_KEY, j)


def interior_key(c):
    return gtsam.symbol(INTERIOR_KEY, c)


def ccd_key(i, camera=0):
    return gtsam.symbol(CCD_KEY, camera * 100 + i)


def mounting_key(c):
    return gtsam.symbol(MOUNTING_KEY, c)


def time_offset_key(j):
    return gtsam.symbol(TIME_OFFSET_KEY, j)


def point_key(n):
    return gtsam.symbol(POINT_KEY, n)


def key_name(key):
    s = gtsam.Symbol(key)
    return f"{chr(s.chr())}{s.index()}"
