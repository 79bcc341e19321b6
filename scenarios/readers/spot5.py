"""SPOT 5 HRG/HRS level 1A scene, DIMAP v1 (Dimap_Document, METADATA_PROFILE SPOTSCENE_1A).

Conventions (checked against the Dataset_Frame corners, see tests/test_readers.py):
- Pixels: rows and columns 1-based, integers at pixel centres (PIXEL_ORIGIN 1); column
  `col` is seen by detector DETECTOR_ID = col. pbcal C = col - 1, L = row - 1.
- Time: UTC. t(row) = SCENE_CENTER_TIME + (row - SCENE_CENTER_LINE) * LINE_PERIOD, so
  t_first = SCENE_CENTER_TIME + (1 - SCENE_CENTER_LINE) * LINE_PERIOD.
- Ephemeris: Data_Strip/Ephemeris/Points, ECEF position and velocity (the velocity is the
  Earth-fixed one: it matches the derivative of the positions to 4e-4 m/s), 8-point
  Lagrange on positions and on velocities.
- Orbital frame from the interpolated ECEF position P and velocity V as given:
  Z = P/|P|, X = V x Z/|V x Z| (right of track), Y = Z x X (along track).
- Attitude: Corrected_Attitudes yaw, pitch, roll [rad] at 8 Hz (OUT_OF_RANGE = 'Y' samples
  dropped), linearly interpolated. For historical reasons they are given in the frame
  (-X, -Y, Z) (SPOT geometry handbook): navigation -> orbital frame
  A = R_X(-pitch) R_Y(-roll) R_Z(yaw) (active elementary rotations, pbcal.factors.rotation).
- Look angles: per detector PSI_X (along track), PSI_Y (across track) [rad]; look vector in
  the navigation frame (-tan PSI_Y, tan PSI_X, -1), linearly interpolated between detectors.
  pbcal's camera frame: x_c = tan PSI_X (along, = Y_nav), y_c = tan PSI_Y (= -X_nav), f = 1,
  camera_to_body = R_Z(+90 deg).
"""

import numpy as np

from pbcal.factors.ephemeris import (AngleSampleAttitude, MetadataPlatform,
                                     OrbitalFrameAttitude)
from pbcal.factors.look_angles import LookAngleInterior, TableOfColumn
from pbcal.factors.rotation import rotation_zyx_with_derivatives
from pbcal.factors.sensor_model import ImageModel

from ..xmldoc import XmlDoc
from .metadata import MetadataImage, TimeScale, check_coverage, sampled_ephemeris, single_array_camera

CAMERA_TO_NAV = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
DS = "Data_Strip"


def spot_attitude_matrix(angles):
    """Navigation -> orbital frame A = R_X(-pitch) R_Y(-roll) R_Z(yaw) of angles (N, 3) =
    (yaw, pitch, roll), and dA/d(yaw, pitch, roll) (N, 3, 3, 3).

    Written with pbcal's R_Z(k) R_Y(p) R_X(w): A = [R_Z(-yaw) R_Y(roll) R_X(pitch)]^T."""
    yaw, pitch, roll = (angles[:, i] for i in range(3))
    R, dR = rotation_zyx_with_derivatives(pitch, roll, -yaw)      # d/d(pitch, roll, -yaw)
    A = np.swapaxes(R, -1, -2)
    dRt = np.swapaxes(dR, -2, -3)                                  # transpose each slice
    return A, np.stack([-dRt[..., 2], dRt[..., 0], dRt[..., 1]], -1)


def read_spot5(path, n_points=8):
    """MetadataImage of a SPOT 5 level 1A DIMAP scene (ImageModel + Dataset_Frame corners and
    scene centre, on the ellipsoid: h = 0)."""
    doc = XmlDoc(path, root_tag="Dimap_Document")
    profile = doc.text("Metadata_Id/METADATA_PROFILE")
    if not profile.startswith("SPOTSCENE"):
        raise ValueError(f"{doc.path}: METADATA_PROFILE {profile!r} is not a SPOT scene")
    stamp = doc.find(f"{DS}/Sensor_Configuration/Time_Stamp")
    centre_time = doc.text("SCENE_CENTER_TIME", stamp)
    ts = TimeScale(centre_time, doc.path)
    line_period = doc.float("LINE_PERIOD", stamp)
    if not line_period > 0:
        raise ValueError(f"{doc.path}: LINE_PERIOD must be positive")
    centre_line = doc.float("SCENE_CENTER_LINE", stamp)
    t_first = (1.0 - centre_line) * line_period
    n_lines = doc.int("Raster_Dimensions/NROWS")
    n_cols = doc.int("Raster_Dimensions/NCOLS")

    pts = doc.findall(f"{DS}/Ephemeris/Points/Point", at_least=n_points)
    ephemeris = sampled_ephemeris(doc, ts, pts, "TIME", lambda e: [doc.float(f"Location/{k}", e) for k in "XYZ"],
                                  lambda e: [doc.float(f"Velocity/{k}", e) for k in "XYZ"], n_points)

    ang = doc.findall(f"{DS}/Satellite_Attitudes/Corrected_Attitudes/Corrected_Attitude/Angles", at_least=2)
    keep = [a for a in ang if (a.findtext("OUT_OF_RANGE") or "N").strip() != "Y"]
    if len(keep) < 2:
        raise ValueError(f"{doc.path}: fewer than 2 valid Corrected_Attitude angles")
    ta = np.array([ts.seconds(doc.text("TIME", a)) for a in keep])
    ypr = np.array([[doc.float(k, a) for k in ("YAW", "PITCH", "ROLL")] for a in keep])
    order = np.argsort(ta)
    relative = AngleSampleAttitude(ta[order], ypr[order], spot_attitude_matrix, n_points=2)
    attitude = OrbitalFrameAttitude(ephemeris, relative)

    looks = doc.findall(f"{DS}/Sensor_Configuration/Instrument_Look_Angles_List/Instrument_Look_Angles/"
                        "Look_Angles_List/Look_Angles", at_least=2)
    det = np.array([doc.int("DETECTOR_ID", a) for a in looks])
    psi_x = np.array([doc.float("PSI_X", a) for a in looks])
    psi_y = np.array([doc.float("PSI_Y", a) for a in looks])
    order = np.argsort(det)
    det, psi_x, psi_y = det[order], psi_x[order], psi_y[order]
    if np.any(np.diff(det) != 1):
        raise ValueError(f"{doc.path}: DETECTOR_ID values are not consecutive")
    # detector d sees column d (1-based): pbcal C = d - 1
    interior = LookAngleInterior(along=TableOfColumn(psi_x, det[0] - 1.0),
                                 across=TableOfColumn(psi_y, det[0] - 1.0), tangent=True)

    src = "Dataset_Sources/Source_Information/Scene_Source"
    name = "SPOT{}-{}{}".format(doc.root.findtext(f"{src}/MISSION_INDEX") or "5",
                                doc.root.findtext(f"{src}/INSTRUMENT") or "",
                                doc.root.findtext(f"{src}/INSTRUMENT_INDEX") or "")
    camera = single_array_camera(name, interior, n_cols, n_lines, line_period)
    check_coverage(doc.path, "ephemeris", ephemeris.times, t_first, line_period, n_lines)
    check_coverage(doc.path, "attitude", relative.times, t_first, line_period, n_lines)
    platform = MetadataPlatform(name, ephemeris, attitude, t_first, camera_to_body=CAMERA_TO_NAV)
    model = ImageModel(camera, platform, interior=interior)

    frame = []
    for v in doc.findall("Dataset_Frame/Vertex", at_least=4) + doc.findall("Dataset_Frame/Scene_Center"):
        frame.append(dict(row=doc.float("FRAME_ROW", v), col=doc.float("FRAME_COL", v),
                          lon=doc.float("FRAME_LON", v), lat=doc.float("FRAME_LAT", v), h=0.0))
    return MetadataImage(doc.path, name, model, n_lines, n_cols, 1.0, ts, t_first, frame_points=frame,
                         notes={"time": "UTC", "scene_center_line": centre_line})
