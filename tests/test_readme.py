"""The README's walk-through, as a user pastes it into a fresh shell in the clone's folder:
every fenced bash block except the set-up commands (pip install, the whole test suite and
its quick tier: they would install and recurse) runs with bash -e in an empty folder where
`.venv/bin` is this environment's scripts folder (and on PATH); every block must exit 0."""

import os
import re
import subprocess
import sysconfig
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
SETUP = ("pip install", "pytest")                  # the opening commands: set-up, not the walk-through


def walkthrough_blocks():
    blocks = re.findall(r"^```bash\n(.*?)^```", README.read_text(encoding="utf-8"), flags=re.S | re.M)
    return [b for b in blocks if not any(s in b for s in SETUP)]


def test_readme_has_the_setup_commands_and_a_walkthrough():
    blocks = re.findall(r"^```bash\n(.*?)^```", README.read_text(encoding="utf-8"), flags=re.S | re.M)
    setup = [line for b in blocks for line in b.splitlines() if line and not line.startswith("#")
             and any(s in line for s in SETUP)]
    assert len(setup) == 3 and all(line.startswith("python3.11 -m venv .venv && .venv/bin/pip install -e")
                                   for line in setup), setup
    assert "pbcal run" in setup[0]
    assert setup[1].endswith(".venv/bin/python -m pytest") and setup[2].endswith('pytest -m "not slow"')
    commands = [line for b in walkthrough_blocks() for line in b.splitlines() if line.strip()]
    assert commands and all(c.startswith(".venv/bin/") for c in commands), commands


@pytest.mark.slow
def test_readme_walkthrough_runs_in_a_fresh_shell(tmp_path):
    scripts = Path(sysconfig.get_path("scripts"))
    assert (scripts / "pbcal").exists(), f"pbcal is not installed in {scripts}"
    (tmp_path / ".venv").mkdir()
    (tmp_path / ".venv" / "bin").symlink_to(scripts)
    env = {"PATH": f"{tmp_path / '.venv' / 'bin'}{os.pathsep}/usr/bin:/bin", "HOME": str(tmp_path / "home"),
           "XDG_DATA_HOME": str(tmp_path / "data"), "LANG": os.environ.get("LANG", "C.UTF-8"), "MPLBACKEND": "Agg"}
    for i, block in enumerate(walkthrough_blocks()):
        r = subprocess.run(["bash", "-e", "-c", block], cwd=tmp_path, env=env, capture_output=True, text=True,
                           timeout=600)
        assert r.returncode == 0, f"README block {i} failed ({r.returncode}):\n{block}\n{r.stdout[-2000:]}\n" \
                                  f"{r.stderr[-3000:]}"
    assert (tmp_path / "work" / "cal" / "result" / "results.json").exists()
    assert (tmp_path / "work" / "pleiades" / "solved.RPB").exists()
