"""The layers of pbcal (tests/layers.py): no import cycle between modules, function-level
imports included, and no import against the layer order. Read from the source with ast."""

from pathlib import Path

from layers import LAYERS, against_layers, cycles, layer_of, read_graph, top_level_modules

ROOT = Path(__file__).resolve().parent.parent


def test_no_import_cycle():
    assert cycles(read_graph(ROOT)) == []


def test_no_import_against_the_layers():
    assert against_layers(read_graph(ROOT)) == []


def test_every_module_has_a_layer():
    g = read_graph(ROOT)
    assert all(0 <= layer_of(m) < len(LAYERS) for m in g.modules)


def test_graphs_is_rooms():
    assert top_level_modules(ROOT) == ["__init__.py"]


def test_an_upward_import_is_caught(tmp_path):
    """The checker itself: an adjustment module importing a builder is reported, and two
    modules importing each other inside functions are a cycle."""
    for d in ("factors", "measure", "scenarios", "graphs/adjustment", "graphs/builders"):
        (tmp_path / d).mkdir(parents=True)
        (tmp_path / d / "__init__.py").write_text("")
    (tmp_path / "graphs/adjustment/a.py").write_text("def f():\n    from ..builders import b\n")
    (tmp_path / "graphs/builders/b.py").write_text("from ..adjustment import a\n")
    g = read_graph(tmp_path)
    assert against_layers(g) == [("graphs.adjustment.a", "graphs.builders"), ("graphs.adjustment.a", "graphs.builders.b")]
    assert cycles(g) == [["graphs.adjustment.a", "graphs.builders.b"]]


def test_type_checking_imports_are_read(tmp_path):
    """An import under a module-level `if TYPE_CHECKING:` is an edge like any other: naming
    another module's types depends on it (the shared type moves down a layer instead)."""
    for d in ("factors", "measure", "scenarios", "graphs/adjustment", "graphs/builders"):
        (tmp_path / d).mkdir(parents=True)
        (tmp_path / d / "__init__.py").write_text("")
    (tmp_path / "graphs/adjustment/a.py").write_text(
        "from typing import TYPE_CHECKING\n\nif TYPE_CHECKING:\n    from ..builders import b\n")
    (tmp_path / "graphs/builders/b.py").write_text("from ..adjustment import a\n")
    g = read_graph(tmp_path)
    assert against_layers(g) == [("graphs.adjustment.a", "graphs.builders"), ("graphs.adjustment.a", "graphs.builders.b")]
    assert cycles(g) == [["graphs.adjustment.a", "graphs.builders.b"]]


def test_a_package_init_is_part_of_the_import(tmp_path):
    """Importing scenarios.readers.metadata runs scenarios/readers/__init__.py first: when that
    imports a module that imports back, it is a cycle (scenarios.rpc <-> scenarios.readers once)."""
    for d in ("factors", "measure", "scenarios/readers", "graphs"):
        (tmp_path / d).mkdir(parents=True)
        (tmp_path / d / "__init__.py").write_text("")
    (tmp_path / "scenarios/readers/__init__.py").write_text("from .pleiades import read\n")
    (tmp_path / "scenarios/readers/pleiades.py").write_text("from pbcal.scenarios.rpc import f\n")
    (tmp_path / "scenarios/readers/metadata.py").write_text("")
    (tmp_path / "scenarios/rpc.py").write_text("from .readers.metadata import X\n")
    assert cycles(read_graph(tmp_path)) == [["scenarios.readers", "scenarios.readers.pleiades", "scenarios.rpc"]]
