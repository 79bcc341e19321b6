"""DigitalGlobe / Maxar level 1B (Basic) product, ISD XML (<isd> with IMD, EPH, ATT, GEO,
RPB, TIL): WorldView-1/2/3, QuickBird, GeoEye use the same layout.

Conventions (checked against the product's RPB, see tests/test_readers.py):
- Pixels: 0-based, integers at pixel centres (TIL corner offsets 0 .. NUMCOLUMNS - 1, RPB
  with its first pixel centre at (0, 0)): pbcal C = col, L = row.
- Time: UTC. Line times from IMD/IMAGE TLCTIME + the TLCLIST (line, seconds) table, which
  must be linear (constant line period); SCANDIRECTION 'Reverse' gives a *negative* line
  period (later lines exposed earlier), which ImageModel handles as it stands.
- Ephemeris: EPH EPHEMLIST (index, X, Y, Z, VX, VY, VZ, covariances), ECEF, sample i
  (1-based) at STARTTIME + (i - 1) TIMEINTERVAL; 8-point Lagrange.
- Attitude: ATT ATTLIST (index, q1, q2, q3, q4, covariances), scalar last, body -> ECEF,
  same timing rule; component-wise Lagrange (`attitude_points`, default 4).
- Camera (GEO): detector c (0-based) at (DETORIGINX, DETORIGINY - c DETPITCH) in the camera
  frame [mm], ray (x, y, +PRINCIPAL_DISTANCE) (the DG camera looks along +z); CAMERA_ATTITUDE
  QCS1..4 (scalar last) camera -> body. pbcal's camera (ray (x_c, y_c, -f)) is the DG camera
  turned by pi about x: x_c = DETORIGINX, y_c = c DETPITCH - DETORIGINY, f = PD, realised as a
  one-CCD focal-plane camera with pbcal's own InteriorModel (nominal interior state).
  DETROTANGLE, optical distortion and a perspective-centre offset must be zero here (they
  raise: not needed for this product, conventions not checked).
- Velocity aberration (with light time): the ray seen by the camera is turned towards the
  motion by beta = (V_ECEF + omega_E x (S - G)) / c; modelled per line as the small rotation
  of ``pbcal.factors.ephemeris.aberration_rotation``, and its image-scale part by the focal
  length PD (1 + beta_z) (beta_z at the scene centre, ~1e-5 here).
- Atmospheric refraction: DG's geometry (hence its RPB) includes it: without it the model
  is off by ~2.2 lines along track, varying by ~0.26 px per km of height, as a standard
  atmosphere predicts at this 28 deg incidence. Modelled per line for one reference height
  (``pbcal.factors.ephemeris.refraction_rotation``).
"""

import numpy as np

from pbcal.factors.constants import C_LIGHT
from pbcal.factors.ephemeris import LagrangeEphemeris, MetadataPlatform, QuaternionSampleAttitude, aberration_velocity
from pbcal.factors.quaternion import quaternion_to_rotation
from pbcal.factors.focal_plane import Camera, CCDLayout
from pbcal.factors.interior import interior_state
from pbcal.factors.sensor_model import ImageModel

from pbcal.scenarios.rpc import read_isd_rpb
from ..xmldoc import XmlDoc
from .metadata import MetadataImage, TimeScale, check_coverage, check_unit_quaternions

DG_TO_PBCAL = np.diag([1.0, -1.0, -1.0])     # pbcal camera -> DG camera (its own inverse)


def _samples(doc, group, item, width):
    node = doc.find(group)
    ts_start = doc.text("STARTTIME", node)
    dt = doc.float("TIMEINTERVAL", node)
    rows = doc.findall(f"{item}List/{item}", node, at_least=2)
    data = np.array([_row(doc, r, width, f"{group}/{item}List/{item}") for r in rows])
    n = doc.int("NUMPOINTS", node)
    if n != data.shape[0]:
        raise ValueError(f"{doc.path}: {group} NUMPOINTS {n} but {data.shape[0]} {item} rows")
    return ts_start, dt, data


def _row(doc, el, width, where):
    try:
        v = np.array([float(x) for x in (el.text or "").split()])
    except ValueError:
        raise ValueError(f"{doc.path}: {where} is not numeric") from None
    if v.size < width:
        raise ValueError(f"{doc.path}: {where} has {v.size} numbers, expected at least {width}")
    return v[:width]


def read_worldview(path, n_points=8, attitude_points=4, aberration=True, refraction=True, refraction_height=None):
    """MetadataImage of a DigitalGlobe level 1B ISD XML (ImageModel + RPB + IMD corners with
    their heights).

    `aberration`: model the velocity aberration (per-line rotation + the focal scale
    1 + beta_z of the scene centre). `refraction`: model atmospheric refraction for rays
    reaching `refraction_height` (default: the RPB's HEIGHTOFFSET, the scene's mean height)."""
    doc = XmlDoc(path, root_tag="isd")
    img = doc.find("IMD/IMAGE")
    n_lines = doc.int("IMD/NUMROWS")
    n_cols = doc.int("IMD/NUMCOLUMNS")
    tlc_time = doc.text("TLCTIME", img)
    ts = TimeScale(tlc_time, doc.path)
    tlc = np.array([_row(doc, r, 2, "IMD/IMAGE/TLCLISTList/TLCLIST") for r in doc.findall("TLCLISTList/TLCLIST", img)])
    if tlc.shape[0] == 1:
        rate = doc.float("AVGLINERATE", img)
        sign = -1.0 if (img.findtext("SCANDIRECTION") or "").strip().lower() == "reverse" else 1.0
        line_period, t0 = sign / rate, tlc[0, 1] - tlc[0, 0] * sign / rate
    else:
        A = np.stack([np.ones(tlc.shape[0]), tlc[:, 0]], -1)
        (t0, line_period), *_ = np.linalg.lstsq(A, tlc[:, 1], rcond=None)
        if np.max(np.abs(A @ [t0, line_period] - tlc[:, 1])) > 1e-7:
            raise ValueError(f"{doc.path}: TLCLIST is not linear (variable line rate is not supported)")
    t_first = float(t0)                                   # seconds from TLCTIME

    e_start, e_dt, eph = _samples(doc, "EPH", "EPHEMLIST", 7)
    a_start, a_dt, att = _samples(doc, "ATT", "ATTLIST", 5)
    te = ts.seconds(e_start) + (eph[:, 0] - 1.0) * e_dt
    ta = ts.seconds(a_start) + (att[:, 0] - 1.0) * a_dt
    ephemeris = LagrangeEphemeris(te, eph[:, 1:4], eph[:, 4:7], n_points=n_points)
    check_unit_quaternions(doc.path, "ATTLIST", att[:, 1:5], [f"at sample {i:.0f}" for i in att[:, 0]])
    attitude = QuaternionSampleAttitude(ta, att[:, 1:5], scalar_first=False, n_points=attitude_points)

    geo = doc.find("GEO")
    pd = doc.float("PRINCIPAL_DISTANCE/PD", geo) * 1e-3
    order = doc.int("OPTICAL_DISTORTION/POLYORDER", geo)
    if order >= 0:
        raise ValueError(f"{doc.path}: GEO optical distortion (POLYORDER {order}) is not supported")
    pc = [doc.float(f"PERSPECTIVE_CENTER/{k}", geo) for k in ("CX", "CY", "CZ")]
    if any(v != 0.0 for v in pc):
        raise ValueError(f"{doc.path}: non-zero GEO PERSPECTIVE_CENTER {pc} is not supported")
    qcs = [doc.float(f"CAMERA_ATTITUDE/QCS{i}", geo) for i in range(1, 5)]
    cam_to_body, _ = quaternion_to_rotation(qcs, scalar_first=False)
    band = doc.text("IMD/BANDID")
    det = doc.find(f"DETECTOR_MOUNTING/BAND_{band}/DETECTOR_ARRAY", geo)
    x0 = doc.float("DETORIGINX", det) * 1e-3
    y0 = doc.float("DETORIGINY", det) * 1e-3
    pitch = doc.float("DETPITCH", det) * 1e-3
    rot = doc.float("DETROTANGLE", det)
    if rot != 0.0:
        raise ValueError(f"{doc.path}: non-zero DETROTANGLE {rot} is not supported")
    # y_c = c * pitch - y0 = (c - (n - 1)/2) * pitch + dy
    dy = (n_cols - 1) / 2.0 * pitch - y0
    layout = CCDLayout(pitch, n_cols, (0,), (n_cols,), (0,), (x0,), (dy,))

    sat = doc.text("IMD/IMAGE/SATID")
    check_coverage(doc.path, "EPH", ephemeris.times, t_first, line_period, n_lines)
    check_coverage(doc.path, "ATT", attitude.times, t_first, line_period, n_lines)
    rpc = read_isd_rpb(doc, pixel_origin=0.0)
    if refraction and refraction_height is None:
        refraction_height = rpc.h_off
    platform = MetadataPlatform(sat, ephemeris, attitude, t_first, camera_to_body=cam_to_body[0] @ DG_TO_PBCAL,
                                aberration=aberration, refraction_height=refraction_height if refraction else None)
    focal = pd
    if aberration:
        # the part of the aberration a rotation cannot carry: image scale 1 / (1 + beta_z)
        ext = platform.exterior({}, np.array([(n_lines - 1) / 2.0 * line_period]))
        beta = np.einsum("nji,nj->ni", ext.R, aberration_velocity(ext.XS, ext.dXS_dtau, ext.R)) / C_LIGHT
        focal = pd * (1.0 + beta[0, 2])
    camera = Camera(sat, focal, layout, float(line_period), n_lines)
    model = ImageModel(camera, platform)
    state = interior_state(layout)                   # nominal interior: all corrections zero

    # IMD corner coordinates with heights. Their pixels are not stated: the TIL offsets say
    # (0 .. NUMCOLUMNS - 1, 0 .. NUMROWS - 1), but the RPB and the physical model both put
    # them at the corners of the collected area (here columns 0 .. ~35179, lines 0 .. ~25243,
    # the last TLC line), so row/col are None.
    frame = []
    b = doc.find(f"IMD/BAND_{band}")
    for key in ("UL", "UR", "LR", "LL"):
        frame.append(dict(row=None, col=None, lon=doc.float(f"{key}LON", b), lat=doc.float(f"{key}LAT", b),
                          h=doc.float(f"{key}HAE", b), name=key))
    return MetadataImage(doc.path, sat, model, n_lines, n_cols, 0.0, ts, t_first, rpc=rpc, frame_points=frame,
                         notes={"time": "UTC", "scan": (img.findtext("SCANDIRECTION") or "").strip()}, state=state)
