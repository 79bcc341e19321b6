"""The type check: mypy over pbcal.factors, pbcal.graphs and pbcal.measure with the
configuration of pyproject.toml ([tool.mypy]) passes with no error.

mypy cannot follow the package-dir mapping of pyproject.toml (pbcal.factors is the folder
factors/, found at run time by the editable install's import hook), so the check runs in a
link tree that has the installed layout: pbcal/__init__.py and pbcal/<package> -> <package>/.

    .venv/bin/python tests/test_types.py

runs the same check and prints mypy's report (paths as in the link tree: pbcal/graphs/...
is graphs/...).

mypy keeps its incremental cache in .mypy_cache/ of the repository (its own default folder,
git-ignored), not in the temporary tree: a module is checked again when it, or a module it
imports, changed (mypy compares each file's size and hash; the link tree's path is
not part of the key), so a later run re-checks what changed instead of every module and the
stubs of numpy, gtsam and scipy again (about 30 s of CPU cold, 1 s warm on this tree). A fresh
clone runs it cold."""

import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("factors", "graphs", "measure", "scenarios")


CACHE = ROOT / ".mypy_cache"


def run_mypy(tree: Path) -> subprocess.CompletedProcess[str]:
    """mypy with the pyproject configuration, run in a link tree made in `tree`, its cache in
    CACHE (module docstring)."""
    (tree / "pbcal").mkdir()
    (tree / "pbcal" / "__init__.py").symlink_to(ROOT / "pbcal" / "__init__.py")
    for name in PACKAGES:
        (tree / "pbcal" / name).symlink_to(ROOT / name, target_is_directory=True)
    return subprocess.run([sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"),
                           "--cache-dir", str(CACHE)],
                          cwd=tree, capture_output=True, text=True)


def test_mypy_passes(tmp_path):
    done = run_mypy(tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr


if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as tmp:
        done = run_mypy(Path(tmp))
    print(done.stdout + done.stderr, end="")
    sys.exit(done.returncode)
