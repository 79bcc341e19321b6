"""Where the tests find the real vendor metadata: tests/data/real (verbatim copies of the
public files of ../shared/data/real, see its README for provenance), so that the tests of
the readers never depend on the checkout's surroundings and never skip."""

from pathlib import Path

REAL = Path(__file__).resolve().parent / "data" / "real"
PLEIADES = sorted((REAL / "pleiades").glob("PHRDIMAP_*.XML"))
assert PLEIADES and (REAL / "spot" / "SPOT5.DIM").is_file(), f"real metadata missing under {REAL}"
