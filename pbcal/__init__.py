"""pbcal: pushbroom sensor orientation and calibration on GTSAM factor graphs.

The code lives in three sub-packages whose folders sit at the top of the
repository: ``factors/`` (sensor physics and GTSAM factors), ``scenarios/``
(sensors, geodesy, simulation, readers) and ``graphs/`` (graph builders,
optimizer loop, statistics, reports, command line).
"""

__version__ = "0.1.0"
