"""The documentation: the job-file reference (docs/job-file.md) against the schema
(graphs.jobs.schema.TABLES) and the parameter blocks of the code, every relative link and
#anchor of README.md and docs/*.md, the mkdocs build (strict, no warnings) and the Python
tutorial (docs/tutorial.md), whose code blocks are run."""

import os
import re
import subprocess
import sys
import tomllib
import unicodedata
from pathlib import Path

import pytest

from pbcal.factors.interior import ccd_blocks, interior_block
from pbcal.factors.mounting import mounting_block
from pbcal.factors.orbit_arc import OrbitArcPropagator
from pbcal.factors.platforms import PLATFORMS, platform
from pbcal.graphs.jobs.schema import TABLES
from pbcal.graphs.builders.product import correction_blocks, focal_plane_block
from pbcal.scenarios.triplet import triplet_camera

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
REFERENCE = DOCS / "job-file.md"
CODE_SPAN = re.compile(r"`([^`]+)`")


def sections(path):
    """{code span of a heading: [table rows (lists of cells)]} of a markdown file; a heading
    with several code spans gives its rows to each."""
    out, current = {}, []
    fenced = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("```"):
            fenced = not fenced
        if fenced:
            continue
        if line.startswith("#"):
            current = [out.setdefault(name, []) for name in CODE_SPAN.findall(line)]
        elif line.startswith("|") and not re.match(r"^\|[-| ]+\|$", line):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            for rows in current:
                rows.append(cells)
    return out


def keyed(rows):
    """{first-column code span: the row's other cells} of a table's rows (header skipped)."""
    return {m[1]: cells[1:] for cells in rows if (m := re.fullmatch(r"`([^`]+)`", cells[0]))}


def test_every_schema_table_is_documented_key_by_key():
    doc = sections(REFERENCE)
    problems = []
    for table, keys in TABLES.items():
        documented = set(keyed(doc.get(table, [])))
        if table not in doc:
            problems.append(f"{table}: no section")
        if documented - keys:
            problems.append(f"{table}: documented but not in the schema: {sorted(documented - keys)}")
        if keys - documented:
            problems.append(f"{table}: in the schema but not documented: {sorted(keys - documented)}")
    assert not problems, "\n".join(problems)


def test_reference_rows_give_type_unit_default_and_meaning():
    doc = sections(REFERENCE)
    for table in TABLES:
        rows = keyed(doc[table])
        for key, cells in rows.items():
            assert len(cells) == 4, (table, key, cells)             # type | unit | default | meaning
            kind, _, default, meaning = cells
            assert kind and default and meaning, (table, key, cells)


def _parameter_blocks():
    att, dt = correction_blocks()
    fp = focal_plane_block()
    blocks = {"interior": interior_block(), "ccd": ccd_blocks(triplet_camera("nadir").layout)[0],
              "mounting": mounting_block()}
    out = {name: dict(zip(b.names, b.units)) for name, b in blocks.items()}
    out["arc state"] = dict(zip(OrbitArcPropagator.names, OrbitArcPropagator.units))
    out["product corrections"] = {n: u for b in (att, dt, fp) for n, u in zip(b.names, b.units)}
    return out


def test_parameter_tables_match_the_blocks():
    doc = sections(REFERENCE)
    for name, expected in _parameter_blocks().items():
        rows = keyed(doc[name])
        assert {k: cells[0] for k, cells in rows.items()} == expected, name


def test_platform_parameter_table_matches_every_registered_model():
    rows = doc_rows = sections(REFERENCE)["platform models"]
    assert doc_rows
    per_model = {}
    for cells in rows:
        m = re.fullmatch(r"`([^`]+)`", cells[0])
        if m:
            for model in cells[2].split():
                assert model in PLATFORMS, (cells, model)
                assert m[1] not in per_model.setdefault(model, {}), (model, m[1])
                per_model[model][m[1]] = cells[1]
    for model in PLATFORMS:
        p = platform(model)
        expected = dict(zip(p.trajectory.names + p.attitude.names, p.trajectory.units + p.attitude.units))
        assert per_model.get(model) == expected, model


def test_reference_toml_examples_use_only_schema_keys():
    text = REFERENCE.read_text(encoding="utf-8")
    blocks = re.findall(r"```toml\n(.*?)```", text, flags=re.S)
    assert blocks
    for block in blocks:
        d = tomllib.loads(block)
        assert set(d) <= TABLES["top level"]
        assert set(d.get("sensor", {})) <= TABLES["[sensor]"]
        for im in d.get("images", []):
            assert set(im) <= TABLES["[[images]]"]
            assert set(im.get("metadata", {})) <= TABLES["[images.metadata]"]
        for key in ("solver", "output"):
            assert set(d.get(key, {})) <= TABLES[f"[{key}]"]


# ---------------------------------------------------------------------------- links

def slug(heading):
    """The anchor mkdocs (Python-Markdown's toc) gives a heading."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)             # links: their text
    text = re.sub(r"[`*_]", lambda m: "" if m[0] == "`" else m[0], text)
    text = unicodedata.normalize("NFKD", text).encode("ascii", "ignore").decode()
    text = re.sub(r"[^\w\s-]", "", text).strip().lower()
    return re.sub(r"[-\s]+", "-", text)


def anchors(path):
    seen, out, fenced = {}, set(), False
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("```"):
            fenced = not fenced
        m = None if fenced else re.match(r"^#{1,6}\s+(.*?)\s*#*$", line)
        if m:
            s = slug(m[1])
            n = seen.get(s, 0)
            out.add(s if n == 0 else f"{s}_{n}")
            seen[s] = n + 1
    return out


def markdown_files():
    return [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]


def links(path):
    """Relative link targets of a markdown file, outside code blocks and code spans."""
    text = re.sub(r"```.*?```", "", path.read_text(encoding="utf-8"), flags=re.S)
    text = re.sub(r"`[^`\n]*`", "", text)
    for target in re.findall(r"\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)", text):
        if not re.match(r"^[a-z][a-z0-9+.-]*:", target):            # http:, https:, mailto:
            yield target


@pytest.mark.parametrize("path", markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_and_anchor_resolves(path):
    bad = []
    for target in links(path):
        file, _, anchor = target.partition("#")
        dest = (path.parent / file).resolve() if file else path
        if not dest.exists():
            bad.append(f"{target}: no such file")
            continue
        if ROOT not in dest.parents and dest != ROOT:
            bad.append(f"{target}: outside the repository")
        if anchor:
            if dest.suffix != ".md":
                bad.append(f"{target}: an anchor into a file that is not markdown")
            elif anchor not in anchors(dest):
                bad.append(f"{target}: no heading with anchor #{anchor} in {dest.name}")
    assert not bad, f"{path.relative_to(ROOT)}:\n" + "\n".join(bad)


def test_slug_follows_mkdocs():
    assert slug("3. Position-rotation platform models (the PRISM paper)") == \
        "3-position-rotation-platform-models-the-prism-paper"
    assert slug("The LM loop and why GTSAM's optimizers are not used") == \
        "the-lm-loop-and-why-gtsams-optimizers-are-not-used"
    assert slug("CCD mosaic: `[sensor.mosaic]`") == "ccd-mosaic-sensormosaic"


# ---------------------------------------------------------------------------- mkdocs

def test_mkdocs_builds_strict_without_warnings(tmp_path):
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(ROOT / "mkdocs.yml"),
                        "-d", str(tmp_path / "site")], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr + r.stdout
    assert "WARNING" not in r.stderr + r.stdout              # (--quiet would hide warnings from --strict)
    assert (tmp_path / "site" / "index.html").exists()
    assert (tmp_path / "site" / "job-file" / "index.html").exists()


def test_every_docs_page_is_in_the_nav():
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    missing = [p.name for p in DOCS.glob("*.md") if not re.search(rf":\s*{re.escape(p.name)}\s*$", nav, flags=re.M)]
    assert not missing, f"pages not in the mkdocs nav: {missing}"


# ---------------------------------------------------------------------------- the tutorial

def test_tutorial_python_blocks_run(tmp_path):
    """The fenced python blocks of docs/tutorial.md, in order, in one namespace, in a fresh
    folder (a subprocess: the tutorial's output files and imports stay out of this one)."""
    blocks = re.findall(r"```python\n(.*?)```", (DOCS / "tutorial.md").read_text(encoding="utf-8"), flags=re.S)
    assert len(blocks) >= 4
    script = tmp_path / "tutorial.py"
    script.write_text("\n\n".join(blocks), encoding="utf-8")
    env = {**os.environ, "PBCAL_HISTORY": str(tmp_path / "history.sqlite"), "MPLBACKEND": "Agg"}
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path, env=env,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]


# ---------------------------------------------------------------------------- the command line

def _parser_commands():
    """{"pbcal COMMAND [SUBCOMMAND]": its option strings (-h/--help aside)} of every command of
    the parser (graphs.cli.parser), the scenarios of `pbcal experiments` with their own parser
    or the options of `pbcal experiments` itself (graphs.cli.experiments.EXPERIMENTS)."""
    import argparse
    from pbcal.graphs.cli.experiments import EXPERIMENTS
    from pbcal.graphs.cli.parser import build_parser, experiments_parser

    def subcommands(parser):
        return next(a.choices for a in parser._actions if isinstance(a, argparse._SubParsersAction))

    def options(parser):
        return {o for a in parser._actions if not isinstance(a, argparse._HelpAction) for o in a.option_strings}

    out = {}
    for name, p in subcommands(build_parser()).items():
        for full in ([f"pbcal experiments {s}" for s in EXPERIMENTS] if name == "experiments" else [f"pbcal {name}"]):
            out[full] = options(p)
    for name, p in subcommands(experiments_parser()).items():
        out[f"pbcal experiments {name}"] = options(p)
    return out


def test_every_command_and_option_of_the_parser_is_in_cli_md():
    """docs/cli.md has a section `pbcal COMMAND` per command and experiment, whose table's first
    column names (in code spans) exactly the options the parser gives that command."""
    doc = sections(DOCS / "cli.md")
    problems = []
    for command, expected in _parser_commands().items():
        if command not in doc:
            problems.append(f"{command}: no section")
            continue
        documented = {span.split()[0] for cells in doc[command] for span in CODE_SPAN.findall(cells[0])
                      if span.startswith("-")}
        if expected - documented:
            problems.append(f"{command}: options not documented: {sorted(expected - documented)}")
        if documented - expected:
            problems.append(f"{command}: documented but not in the parser: {sorted(documented - expected)}")
    assert not problems, "\n".join(problems)
