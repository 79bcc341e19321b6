"""Sanity bounds of what an adjustment holds: beyond them a number is a typo, not a sensor.
The job-file checks (graphs.jobs.schema) refuse a value outside them; the result-folder
checks (graphs.output.jitter_report) refuse a results.json that holds one."""

from .keys import CCDS_PER_CAMERA

# sizes of a sensor definition (CCD keys: graphs.adjustment.keys)
SENSOR_BOUNDS = {"lines": 10_000_000, "detectors": 1_000_000, "ccds": CCDS_PER_CAMERA}
SENSOR_RANGES = {"focal_length_m": (1e-3, 100.0), "pixel_size_m": (1e-7, 1e-3), "line_period_s": (1e-6, 1.0),
                 "view_tilt_deg": (-90.0, 90.0)}
SIGMA_BOUNDS = (1e-15, 1e15)            # a prior sigma outside is a typo in any SI unit pbcal uses
VALUE_BOUND = 1e15                      # a parameter value beyond +-1e15 is a typo in any SI unit pbcal uses
