"""Where the tests find the real vendor metadata: tests/data/real (verbatim copies of public
files, see tests/data/real/README.md for provenance) and the Pleiades product shipped in
scenarios/data, so that the tests of the readers never depend on the checkout's surroundings
and never skip."""

from pathlib import Path

REAL = Path(__file__).resolve().parent / "data" / "real"
# the 2018 Pleiades product ships with the package (pbcal simulate pleiades uses it)
PACKAGED = Path(__file__).resolve().parent.parent / "scenarios" / "data"
PLEIADES = sorted([*(REAL / "pleiades").glob("PHRDIMAP_*.XML"), *PACKAGED.glob("PHRDIMAP_*.XML")],
                  key=lambda p: p.name)
VENTOUX = PACKAGED / "ventoux"     # real images, RPCs, SRTM and EGM96, package data of pbcal simulate ventoux (its PROVENANCE.md)
assert PLEIADES and (REAL / "spot" / "SPOT5.DIM").is_file() and (VENTOUX / "left_image.tif").is_file(), f"real metadata missing under {REAL}"
