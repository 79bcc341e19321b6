"""The solved model of an image, reloaded from a result folder.

A result folder's results.json names the job file and the hash of the job and every file
it read, and holds every parameter's estimate by its label (keys.BlockId). Reloading
re-validates the job, refuses it if any of its files changed since the run (the estimates
would not belong to them), assembles it (so that every block gets its label and key
exactly as in the run) and sets every block to the estimates: the image's ImageModel and
full state are then those of the run's solution, usable for ground-to-image,
image-to-ground and RPC fitting.

Pixels: pbcal's own convention is 0-based pixel centres; `pixel_origin` is the first pixel
centre of the image's own convention (a vendor product's: 1 for DIMAP, 0 for ISD), so that
vendor (col, row) = pbcal (C, L) + pixel_origin.

`ground_ecef`: ECEF coordinates of the job's surveyed ground points observed in the image
(all surveyed points if none is), e.g. for the height range of an RPC fitted to the model.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from pbcal.factors.parameters import ParameterBlock
from pbcal.factors.sensor_model import ImageModel

from ..adjustment.assembler import assemble
from ..adjustment.keys import parameter_label
from ..output.result_folder import read_results
from ..jobs import load_job


@dataclass
class SolvedImage:
    name: str
    model: ImageModel
    state: dict[str, np.ndarray]  # full model state at the solution
    pixel_origin: float           # first pixel centre of the image's own pixel convention
    n_columns: int
    n_lines: int
    result_dir: str
    ground_ecef: np.ndarray | None = None   # (N, 3) ECEF of the job's surveyed points observed in the image
    inputs: list[str] | None = None         # the job file and every file it reads (never to be overwritten)


def solved_images(result_dir: str) -> dict[str, SolvedImage]:
    """{image id: SolvedImage} of every image of the run in `result_dir`."""
    doc = read_results(result_dir)
    job_file = _job_file(result_dir, doc["run"])
    loaded = load_job(job_file, output=os.path.join(result_dir, ".reload"))
    if loaded.job_hash != doc["run"].get("job_hash_sha256"):
        raise ValueError(f"{result_dir}: the job {job_file} or one of its files changed since the run "
                         f"(hash {loaded.job_hash[:12]} vs {str(doc['run'].get('job_hash_sha256'))[:12]}); "
                         f"rerun the job")
    adj = loaded.adjustment
    asm = assemble(adj)
    est = doc["estimates"]
    solved: dict[int, ParameterBlock] = {}
    for bid, block in asm.block_ids:
        names = [parameter_label(bid.label, n) for n in block.names]
        missing = [n for n in names if n not in est]
        if missing:
            raise ValueError(f"{result_dir}: results.json lacks {', '.join(missing[:5])}")
        try:
            solved[bid.key] = block.with_values([float(est[n]["value"]) for n in names])
        except (TypeError, ValueError, KeyError):
            raise ValueError(f"{result_dir}/results.json: the estimates of {bid.label} are not finite "
                             f"numbers ({', '.join(names[:3])}, ...)") from None
    out = {}
    ground = adj.ground
    for img in adj.images:
        seen = set(img.measurements.point_ids)
        rows = [i for i, p in enumerate(ground.ids) if p in seen] or list(range(len(ground.ids)))
        model = asm.models[img.name]
        product = loaded.products.get(img.name)
        out[img.name] = SolvedImage(img.name, model, asm.state(img.name, solved),
                                    product.pixel_origin if product is not None else 0.0,
                                    product.n_columns if product is not None else model.camera.layout.n_image_columns,
                                    model.camera.n_lines, result_dir, ground.X[rows], list(loaded.files) + [job_file])
    return out


def _job_file(result_dir: str, run: Mapping[str, Any]) -> str:
    """The run's job file as seen from the result folder given (its path relative to the
    result folder, so that a job folder copied or moved with its result is read from the copy,
    never from the original), else its absolute path when the result folder was moved alone;
    the job hash then checks it is the run's job."""
    rel = run.get("job_file_from_result")
    for path in (os.path.join(result_dir, rel) if isinstance(rel, str) and rel else None, run.get("job_file")):
        if isinstance(path, str) and path and os.path.isfile(path):
            return path
    raise ValueError(f"{result_dir}: the run's job file {run.get('job_file')} is not there any more (nor at "
                     f"{run.get('job_file_from_result')} from the result folder)")


def solved_image(result_dir: str, image_id: str) -> SolvedImage:
    """The SolvedImage `image_id` of the run in `result_dir`."""
    images = solved_images(result_dir)
    if image_id not in images:
        raise ValueError(f"{result_dir}: no image {image_id!r}; images: {', '.join(images)}")
    return images[image_id]
