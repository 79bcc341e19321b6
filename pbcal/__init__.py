"""pbcal: pushbroom sensor orientation and calibration on GTSAM factor graphs.

The code lives in three sub-packages whose folders sit at the top of the
repository: ``factors/`` (sensor physics and GTSAM factors), ``scenarios/``
(sensors, geodesy, simulation, readers) and ``graphs/`` (graph builders,
optimizer loop, statistics, reports, command line).

BLAS threads: pbcal's dense linear algebra works on small matrices, where a
multi-threaded OpenBLAS spends more time spinning than computing (measured with
bench/single_image.py: the experiment matrix 5.7 s with the default threads, 2.5 s
with one). Unless the user has chosen, pbcal asks for one BLAS thread; this takes
effect when pbcal is imported before numpy.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
