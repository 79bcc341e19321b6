"""How a job becomes a graph and is solved and judged, in rooms by layer (lowest first; a
module imports its own room and those below it, tests/test_layers.py):

- ``adjustment``: parameter identity, the one assembler, the solve step and its result;
- ``builders``: orientation, calibration, strip and product jobs as configurations of it;
- ``analysis``: reliability, uncertainty, pre-analysis;
- ``output``: results.json, reports, plots, units, progress;
- ``history``: the calibration history;
- ``jobs``: job files (schema, inputs, images, load, write);
- ``products``: the solved model of a result folder (locate, export);
- ``experiments``: the studies of the two papers and the built-in simulated jobs;
- ``cli``: the command line.

The Python API of docs/tutorial.md is re-exported here, imported when first used (so that
``pbcal --help`` does not import the solver):
"""

from importlib import import_module

_API = {
    "SIMULATED_JOBS": "experiments.simulate",
    "JobError": "jobs.schema",
    "load_job": "jobs.load",
    "toml_text": "jobs.write",
    "assemble": "adjustment.assembler",
    "solve_adjustment": "adjustment.result",
    "write_result_folder": "output.result_folder",
    "locate": "products.locate",
    "locate_inverse": "products.locate",
}
__all__ = sorted(_API)


def __getattr__(name: str) -> object:
    if name not in _API:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f".{_API[name]}", __name__), name)
