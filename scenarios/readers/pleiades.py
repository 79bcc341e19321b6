"""Pleiades 1A/1B primary (sensor) product, DIMAP v1 (PHR_Dimap_Document): the CNES
"perfect sensor" geometry of Geometric_Data/Sensor_Model_Characteristics.

Conventions (checked against the embedded vendor RPC, see tests/test_readers.py):
- Pixels: rows and columns are 1-based with integers at pixel centres (PIXEL_ORIGIN 1,
  RASTER_CS_TYPE POINT): pbcal C = col - 1, L = row - 1.
- Time: UTC. t(row) = UTC_Sensor_Model_Range/START + (row - 1) * SENSOR_LINE_PERIOD
  (the period is given in ms), i.e. t_first = START and L * dt as in pbcal.
- Ephemeris: Sensor_Ephemeris ECEF positions/velocities (UTC_TIME), 8-point Lagrange.
- Attitude: quaternion components Q0..Q3 are polynomials of s = (t - OFFSET) / SCALE with t
  in UTC seconds of the day; Q0 is the scalar; the quaternion maps the sensor frame to ECEF.
- Look directions: in the sensor frame (PsiY(c), -PsiX(c), 1) (no tangent), PsiX, PsiY
  polynomials of the retina column c = col - FIRST_COL (Position_In_Retina).
  pbcal's camera frame (ray (x_c, y_c, -1)) is the sensor frame turned by pi about x:
  camera_to_body = diag(1, -1, -1), so x_c = PsiY(c) (along track), y_c = PsiX(c).
"""

import numpy as np

from pbcal.factors.ephemeris import MetadataPlatform, QuaternionPolynomialAttitude
from pbcal.factors.look_angles import LookAngleInterior, PolynomialOfColumn
from pbcal.factors.sensor_model import ImageModel

from pbcal.scenarios.rpc import read_dimap_global_rfm
from ..xmldoc import XmlDoc
from .metadata import (MetadataImage, TimeScale, check_coverage, check_unit_quaternions, sampled_ephemeris,
                       single_array_camera)

SENSOR_TO_CAMERA = np.diag([1.0, -1.0, -1.0])     # camera -> sensor (its own inverse)
SMC = "Geometric_Data/Sensor_Model_Characteristics"


def _polynomial(doc, node, name):
    deg = doc.int(f"{name}/DEGREE", node)
    c = doc.floats(f"{name}/COEFFICIENTS", node)
    if c.size != deg + 1:
        raise ValueError(f"{doc.path}: {name} has {c.size} coefficients for degree {deg}")
    return c


def read_pleiades(path, n_points=8):
    """MetadataImage of a Pleiades DIMAP v1 sensor product (ImageModel + vendor RPC +
    Dataset_Frame corners)."""
    doc = XmlDoc(path, root_tag="PHR_Dimap_Document")
    smc = doc.find(SMC)
    start = doc.text("UTC_Sensor_Model_Range/START", smc)
    ts = TimeScale(start, doc.path)           # origin: the first line
    t_first = ts.seconds(start)
    line_period = doc.float("SENSOR_LINE_PERIOD", smc) * 1e-3
    if not line_period > 0:
        raise ValueError(f"{doc.path}: SENSOR_LINE_PERIOD must be positive")
    n_lines = doc.int("Raster_Dimensions/NROWS")
    n_cols = doc.int("Raster_Dimensions/NCOLS")

    pts = doc.findall("Sensor_Ephemeris/Point_List/Point", smc, at_least=n_points)
    ephemeris = sampled_ephemeris(doc, ts, pts, "UTC_TIME", lambda e: doc.floats("LOCATION_VALUES", e, n=3),
                                  lambda e: doc.floats("VELOCITY_VALUES", e, n=3), n_points)

    att = doc.find("Sensor_Attitudes", smc)
    coeffs = [_polynomial(doc, att, f"Polynomial_Models/Q{i}") for i in range(4)]
    K = max(c.size for c in coeffs)
    C = np.zeros((4, K))
    for i, c in enumerate(coeffs):
        C[i, :c.size] = c
    offset, scale = ts.seconds_of_day(doc.float("OFFSET", att)), doc.float("SCALE", att)
    if abs(offset) > 3600.0:
        raise ValueError(f"{doc.path}: attitude OFFSET is {offset:.1f} s from the first line "
                         "(expected UTC seconds of the acquisition day)")
    attitude = QuaternionPolynomialAttitude(C, offset, scale, scalar_first=True)
    lines = np.linspace(0.0, n_lines - 1.0, 101)
    check_unit_quaternions(doc.path, "Sensor_Attitudes/Polynomial_Models", attitude.quaternion(
        t_first + lines * line_period)[0], [f"at line {L:.0f}" for L in lines])

    svm = doc.find("Sensor_Viewing_Model", smc)
    first_col = doc.float("Position_In_Retina/FIRST_COL", svm)
    psi_x = PolynomialOfColumn(_polynomial(doc, svm, "Viewing_Directions/PsiX_Model"), offset=first_col - 1.0)
    psi_y = PolynomialOfColumn(_polynomial(doc, svm, "Viewing_Directions/PsiY_Model"), offset=first_col - 1.0)
    interior = LookAngleInterior(along=psi_y, across=psi_x, tangent=False)

    name = "Pleiades-" + (doc.root.findtext("Data_Strip/Data_Strip_Identification/PLATFORM_SERIAL_NUMBER") or "?")
    camera = single_array_camera(name, interior, n_cols, n_lines, line_period)
    check_coverage(doc.path, "ephemeris", ephemeris.times, t_first, line_period, n_lines)
    platform = MetadataPlatform(name, ephemeris, attitude, t_first, camera_to_body=SENSOR_TO_CAMERA)
    model = ImageModel(camera, platform, interior=interior)

    frame = []
    for v in doc.findall("Product_Frame/Dataset_Frame/Vertex", at_least=4) + \
            doc.findall("Product_Frame/Dataset_Frame/Center"):
        frame.append(dict(row=doc.float("ROW", v), col=doc.float("COL", v), lon=doc.float("LON", v),
                          lat=doc.float("LAT", v), h=None))
    rpc = read_dimap_global_rfm(doc, pixel_origin=1.0)
    return MetadataImage(doc.path, name, model, n_lines, n_cols, 1.0, ts, t_first, rpc=rpc, frame_points=frame,
                         notes={"time": "UTC", "ephemeris_span": ephemeris.span})
