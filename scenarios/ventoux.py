"""The real Pleiades 1B stereo pair over Mont Ventoux (2013-08-05) that ships with pbcal as
package data (scenarios/data/ventoux, its PROVENANCE.md: CNES shareloc's public test data,
Apache-2.0): two panchromatic crops with their crop origins, the full scenes' RPCs (the
right one also with a known 60-line along-track bias, ``right_image_bias.geom``), the SRTM 3"
tile under the scene and the EGM96 geoid grid. ``pbcal simulate ventoux`` copies them into
the job it writes (graphs.jobs.write.write_ventoux_job).
"""

import os

__all__ = ["VENTOUX_DIR", "VENTOUX_FILES", "BIAS_LINES", "ventoux_file"]

VENTOUX_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "ventoux")
VENTOUX_FILES = ("left_image.tif", "right_image.tif", "left_image.geom", "right_image.geom", "right_image_bias.geom",
                 "N44E005.hgt", "egm96_15.gtx", "PROVENANCE.md")
BIAS_LINES = 60.0     # right_image_bias.geom: line_off of right_image.geom + 60 lines


def ventoux_file(name: str) -> str:
    """The path of one of VENTOUX_FILES in the package (FileNotFoundError naming it when the
    installation lacks it)."""
    if name not in VENTOUX_FILES:
        raise ValueError(f"{name}: not a file of the Ventoux data ({', '.join(VENTOUX_FILES)})")
    path = os.path.join(VENTOUX_DIR, name)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: the Ventoux package data is missing from this installation")
    return path
