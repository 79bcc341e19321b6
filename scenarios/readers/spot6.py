"""SPOT 6/7 sensor product, DIMAP v2 (Dimap_Document, METADATA_PROFILE S6_SENSOR / S7_SENSOR):
the Geometric_Data/Refined_Model.

Conventions (checked against the Dataset_Extent corners, see tests/test_readers.py):
- Pixels: rows and columns 1-based, integers at pixel centres (Raster_CRS PIXEL_ORIGIN 1):
  pbcal C = col - 1, L = row - 1.
- Time: UTC (Temporal_CRS). t(row) = Time_Range/START + (row - 1) * LINE_PERIOD (given in
  microseconds; START + (NROWS - 1) * LINE_PERIOD = END).
- Ephemeris: ECEF LOCATION_XYZ at ~8 Hz, 8-point Lagrange.
- Attitude: quaternions Q0 (scalar), Q1, Q2, Q3, sensor -> ECEF, at ~32 Hz; component-wise
  Lagrange interpolation (`attitude_points`, default 4) and normalisation.
- Look directions: in the sensor frame (YLOS(c), -XLOS(c), 1), no tangent, with
  XLOS = XLOS_0 + XLOS_1 c, YLOS = YLOS_0 + YLOS_1 c, c = col - FIRST_COL (Swath_Range), as
  for Pleiades: camera_to_body = diag(1, -1, -1), x_c = YLOS, y_c = XLOS.
- Instrument_Biases must be zero (a non-zero bias raises: its convention is not checked here).
- The Dataset_Extent corners carry no height (the product was ground-set on a DEM,
  GROUND_SETTING true); ``extent_heights`` finds, per corner, the ellipsoidal height at which
  the model's ray passes through the stated lon/lat.
"""

import numpy as np

from pbcal.factors.ephemeris import MetadataPlatform, QuaternionSampleAttitude
from pbcal.factors.frames import geodetic_to_ecef
from pbcal.factors.look_angles import LookAngleInterior, PolynomialOfColumn
from pbcal.factors.sensor_model import ImageModel

from ..xmldoc import XmlDoc
from .metadata import (MetadataImage, TimeScale, check_coverage, check_unit_quaternions, sampled_ephemeris,
                       single_array_camera)

SENSOR_TO_CAMERA = np.diag([1.0, -1.0, -1.0])
RM = "Geometric_Data/Refined_Model"


def read_spot6(path, n_points=8, attitude_points=4, band="P"):
    """MetadataImage of a SPOT 6/7 DIMAP v2 sensor product (ImageModel + Dataset_Extent
    corners, height unknown: h = None)."""
    doc = XmlDoc(path, root_tag="Dimap_Document")
    profile = doc.text("Metadata_Identification/METADATA_PROFILE")
    if not profile.endswith("_SENSOR"):
        raise ValueError(f"{doc.path}: METADATA_PROFILE {profile!r} is not a SPOT 6/7 sensor product")
    rm = doc.find(RM)
    scale_name = (rm.findtext("Coordinate_Reference_System/Temporal_CRS/TEMPORAL_CRS_NAME") or "UTC").strip()
    start = doc.text("Time/Time_Range/START", rm)
    ts = TimeScale(start, doc.path)
    lp = doc.find("Time/Time_Stamp/LINE_PERIOD", rm)
    unit = lp.get("unit", "microsecond")
    factor = {"microsecond": 1e-6, "millisecond": 1e-3, "ms": 1e-3, "second": 1.0, "s": 1.0}.get(unit)
    if factor is None:
        raise ValueError(f"{doc.path}: LINE_PERIOD unit {unit!r} not understood")
    line_period = doc.float("Time/Time_Stamp/LINE_PERIOD", rm) * factor
    if not line_period > 0:
        raise ValueError(f"{doc.path}: LINE_PERIOD must be positive")
    n_lines = doc.int("Raster_Data/Raster_Dimensions/NROWS")
    n_cols = doc.int("Raster_Data/Raster_Dimensions/NCOLS")

    pts = doc.findall("Ephemeris/Point_List/Point", rm, at_least=n_points)
    ephemeris = sampled_ephemeris(doc, ts, pts, "TIME", lambda e: doc.floats("LOCATION_XYZ", e, n=3),
                                  lambda e: doc.floats("VELOCITY_XYZ", e, n=3), n_points)

    qs = doc.findall("Attitudes/Quaternion_List/Quaternion", rm, at_least=2)
    qt = np.array([ts.seconds(doc.text("TIME", q)) for q in qs])
    qv = np.array([[doc.float(f"Q{i}", q) for i in range(4)] for q in qs])
    check_unit_quaternions(doc.path, "Attitudes/Quaternion_List", qv, [f"at sample {i + 1}" for i in range(len(qv))])
    order = np.argsort(qt)
    attitude = QuaternionSampleAttitude(qt[order], qv[order], scalar_first=True, n_points=attitude_points)

    cal = doc.find("Geometric_Calibration/Instrument_Calibration", rm)
    biases = [doc.float(f"Instrument_Biases/{k}", cal) for k in ("YAW", "PITCH", "ROLL")]
    if any(b != 0.0 for b in biases):
        raise ValueError(f"{doc.path}: non-zero Instrument_Biases {biases} are not supported")
    bands = doc.findall("Band_Calibration_List/Band_Calibration", cal)
    bc = next((b for b in bands if (b.findtext("BAND_ID") or "").strip() == band), None)
    if bc is None:
        raise ValueError(f"{doc.path}: no Band_Calibration for band {band!r}")
    first_col = doc.float("Swath_Range/FIRST_COL", bc)
    los = {k: doc.float(f"Polynomial_Look_Angles/{k}", bc) for k in ("XLOS_0", "XLOS_1", "YLOS_0", "YLOS_1")}
    xlos = PolynomialOfColumn([los["XLOS_0"], los["XLOS_1"]], offset=first_col - 1.0)
    ylos = PolynomialOfColumn([los["YLOS_0"], los["YLOS_1"]], offset=first_col - 1.0)
    interior = LookAngleInterior(along=ylos, across=xlos, tangent=False)

    src = "Dataset_Sources/Source_Identification/Strip_Source"
    name = "{}{}".format(doc.root.findtext(f"{src}/MISSION") or "SPOT", doc.root.findtext(f"{src}/MISSION_INDEX") or "")
    camera = single_array_camera(name, interior, n_cols, n_lines, line_period)
    check_coverage(doc.path, "ephemeris", ephemeris.times, 0.0, line_period, n_lines)
    check_coverage(doc.path, "attitude", attitude.times, 0.0, line_period, n_lines)
    platform = MetadataPlatform(name, ephemeris, attitude, 0.0, camera_to_body=SENSOR_TO_CAMERA)
    model = ImageModel(camera, platform, interior=interior)

    frame = []
    ext = "Dataset_Content/Dataset_Extent"
    for v in doc.findall(f"{ext}/Vertex", at_least=4) + doc.findall(f"{ext}/Center"):
        frame.append(dict(row=doc.float("ROW", v), col=doc.float("COL", v), lon=doc.float("LON", v),
                          lat=doc.float("LAT", v), h=None))
    return MetadataImage(doc.path, name, model, n_lines, n_cols, 1.0, ts, 0.0, frame_points=frame,
                         notes={"time": scale_name})


def extent_heights(image, h0=0.0, tol=1e-4, max_iter=50):
    """For each frame point of `image` (vendor row/col, lon/lat, no height), the ellipsoidal
    height h at which the model's ray of that pixel passes closest to the vertical of
    (lon, lat), and the remaining horizontal distance [m] there.

    Secant iteration on h of the along-ray horizontal offset: the ray point at height h minus
    the point (lon, lat, h), projected on the ray's horizontal direction."""
    out = []
    for p in image.frame_points:
        C, L = image.to_pbcal(p["col"], p["row"])

        def offset(h):
            P = image.image_to_ground(C, L, h)[0]
            Q = geodetic_to_ecef(p["lon"], p["lat"], h)
            return P - Q

        h1, h2 = h0, h0 + 100.0
        d1, d2 = offset(h1), offset(h2)
        u = (d2 - d1) / np.linalg.norm(d2 - d1)          # horizontal ray direction per metre of height
        f1, f2 = d1 @ u, d2 @ u
        for _ in range(max_iter):
            h3 = h2 - f2 * (h2 - h1) / (f2 - f1)
            h1, f1 = h2, f2
            h2 = h3
            d2 = offset(h2)
            f2 = d2 @ u
            if abs(h2 - h1) < tol:
                break
        out.append(dict(row=p["row"], col=p["col"], h=float(h2), miss=float(np.linalg.norm(d2 - (d2 @ u) * u)),
                        along_ray=float(d2 @ u)))
    return out
