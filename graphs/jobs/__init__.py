"""Job files: the schema. A job file becomes an Adjustment (graphs.adjustment.assembler) through
graphs.jobs.schema (typed access, sensors, parameter specs, camera blocks, solver options),
graphs.jobs.inputs (observation and ground-control files), graphs.jobs.images (cameras,
orbit arcs and images by source) and graphs.jobs.load (load_job, per kind); graphs.jobs.write
writes the jobs of the built-in simulated scenarios.

A job file is TOML (``.toml``, read with the standard library's tomllib) or JSON (``.json``,
same structure). It describes a job completely; relative file names are relative to the
job file's folder. Every key is checked (unknown keys are errors, they are usually typos),
every referenced file is read and checked, and only then does anything run. Every error
is a JobError naming the file, the key (or the file and line) and what is wrong.

    kind = "orientation"          # orientation (one image) | calibration (one camera, recorded
                                  # in the history) | strip (cameras, arcs, images of any source)
    name = "my job"               # optional label

    [sensor]                      # a built-in sensor ...
    builtin = "prism-nadir"       # prism-nadir | prism-backward | prism-forward
    # ... or a definition (all SI):
    # name = "CAM"; focal_length_m = 1.939; pixel_size_m = 7.1e-6; line_period_s = 3.7e-4
    # lines = 16000; view_tilt_deg = 0.0
    # mosaic = {ccds = 4, detectors = 4992, overlap = 32, image_columns = 14496, dummy = 0,
    #           stagger_px = [0, 100, 0, 100]}    # optional along-track CCD offsets (staggered)
    # reference_band = "PAN"      # a multi-band camera: the definition above is its reference band ...
    # [[sensor.bands]]            # ... and each further band its own CCD set (factors.focal_plane.Band)
    # name = "NIR"; pixel_size_m = 2.84e-5; line_period_s = 1.48e-3
    # line_delay_s = 0.163        # time of the band's line 0 after the reference band's line 0
    # along_track_offset_m = -3.13e-3   # x of the band's CCD line in the focal plane (across_track_offset_m: y, default 0)
    # mosaic = {ccds = 4, detectors = 1248, overlap = 8, image_columns = 3624}

    [[observations]]              # CSV: point_id,image_id,ccd,column,line,sigma_px[,band]
                                  # band: the row's band name (empty: the reference band); ccd,
                                  # column, line and sigma_px are then in that band's image
    file = "observations.csv"
    pixel_origin = 0              # 0: pbcal (0-based pixel centres), 1: 1-based centres

    [[ground_control]]            # CSV: point_id,x,y,z,sigma_e,sigma_n,sigma_u,role
    file = "ground.csv"
    crs = "EPSG:31982"            # EPSG code or PROJ string: geocentric, projected or geographic;
                                  # z is the ellipsoidal height (vertical/compound CRSs refused)
    axis_order = "xy"             # "xy" (default): x = easting/longitude, y = northing/latitude
                                  # for every CRS; "crs": the CRS's own order (EPSG:4326: lat, lon)

    [[cameras]]                   # strip jobs with several cameras, instead of [sensor] + [camera]
    name = "nadir"; sensor = {builtin = "prism-nadir"}; interior = {x0 = "free"}   # ccd, ccd<i>, mounting

    [[arcs]]                      # strip: an orbit shared by the images on it (graphs.jobs.images)
    name = "pass"; epoch_state = [X, Y, Z, VX, VY, VZ]; span_s = [-60.0, 120.0]; j2 = true
    parameters = {X0 = {mode = "weighted", value = X, sigma = 2.0}, ...}

    [[images]]
    id = "nadir"
    camera = "nadir"              # with [[cameras]]: the image's camera
    platform = "K1"               # orientation: K1 K2 J2-1 J2-2 ON1 ON2 P1 P2; calibration: OA-P OA-K OA-J2
    # ... or arc = "pass" with t_first_s = -2.96 (arc time of line 0) and the attitude parameters,
    # ... or product = "DIM_PHR1B_....XML" (Pleiades, SPOT5, SPOT6, WorldView-1 metadata) with
    # [images.corrections]: attitude = {roll = "free", ...}, time_offset = {dt = ...},
    # focal_plane = {across_scale = "free"}, tau_ref_s (graphs.jobs.images)
    [images.jitter]               # strip (any source) and calibration jobs: high-frequency attitude (graphs.jobs.jitter)
    knot_spacing_s = 0.031; psd_rad2_per_hz = 1.8e-11; corner_hz = 8.0; axes = ["roll", "pitch"]
    [images.metadata]             # orientation: ephemeris state and nominal attitude at line 0
    position_m = [x, y, z]        # ECEF
    velocity_m_s = [vx, vy, vz]   # ECEF
    rotation = [[...], [...], [...]]  # camera -> ECEF rotation matrix
    [images.parameters]           # per-parameter modes (orientation: optional overrides;
    kappa = "free"                #  calibration: every parameter, with its value)
    roll0 = {mode = "weighted", value = 1e-4, sigma = 1e-5}

    [camera]                      # interior, per-CCD and mounting blocks (default: fixed nominal)
    interior = {df = "free", K1 = "free"}
    ccd = {delta = "free"}        # every CCD ...
    ccd1 = {a0 = "fixed"}         # ... then CCD 1 overrides
    mounting = {bX = {mode = "weighted", value = 0.0, sigma = 1.5e-3}}   # calibration only
    band = {shift_x = "free", shift_y = "free", rotation = "free", scale = "free"}   # band alignment
    band_NIR = {scale = "fixed"}  # of every further band, then band <name> overrides (the
                                  # reference band's stays fixed: the datum; factors.band_alignment)

    [solver]                      # max_iterations, relative_tol, absolute_tol, lambda_initial,
                                  # gauss_newton_first (default true), snooping,
                                  # robust = "huber" | {kernel = "cauchy", c = 2.385} (huber cauchy tukey)
    [output]                      # folder (default <job name>-result), correlation_threshold
    [history]                     # calibration: database (path), record (default true)
    [priors]                      # calibration: from_history = "latest" or a run id,
                                  # database, parameters = ["interior.df", ...] (default all)

Geographic CRSs: with the default axis_order = "xy" an EPSG:4326 file gives x = longitude,
y = latitude (degrees), although EPSG defines latitude first; give axis_order = "crs" for
files in the official latitude, longitude order (graphs.jobs.inputs). Sigmas (sigma_px,
sigma_e/n/u) and sensor sizes have sanity bounds (scenarios.files, SENSOR_BOUNDS).

The history database of a calibration run (its priors and its record) is, in order: the
--history given on the command line (load_job's `history`), the job's [priors] or [history]
database (they must agree when both are given), $PBCAL_HISTORY, then the default
(graphs.history.store.default_database).

A parameter spec is a mode string ("free", "fixed", "weighted") or a table
{mode, value, sigma}; "weighted" needs a positive sigma.
"""

from .load import BUILDERS, LoadedJob, apply_priors, load_job
from .schema import KINDS, JobError, parse_document
from .write import (block_specs, toml_text, write_calibration_job, write_orientation_job, write_product_job,
                    write_strip_job, write_truth)

__all__ = ["BUILDERS", "KINDS", "JobError", "LoadedJob", "apply_priors", "block_specs", "load_job",
           "parse_document", "toml_text", "write_calibration_job", "write_orientation_job", "write_product_job",
           "write_strip_job", "write_truth"]
