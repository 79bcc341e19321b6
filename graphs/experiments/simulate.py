"""The built-in simulated scenarios of ``pbcal simulate``: each writes a complete job
(job.toml, its CSV files and truth.json, the true value of every parameter by its
results.json name) from a simulated scene of pbcal.scenarios, configured as the studies of
this room configure it (graphs.experiments.prism, calibration_runs, band_runs, jitter_runs),
through the job writers of graphs.jobs.write.
"""

from collections.abc import Callable, Sequence

from pbcal.factors.interior import CCD, CCD_NAMES, INTERIOR, NAMES as IOP_NAMES
from pbcal.factors.jitter import ANGLES, JITTER
from pbcal.factors.sensor_model import ATTITUDE, TRAJECTORY
from pbcal.measure import min_chip_side
from pbcal.scenarios.calibration_field import FieldPass, simulate_calibration_field
from pbcal.scenarios.chip_field import write_field_chips
from pbcal.scenarios.jitter import IFOV
from pbcal.scenarios.multispectral import sensor_definition, simulate_band_field
from pbcal.scenarios.prism import simulate_prism_scene
from pbcal.scenarios.product_control import simulate_product_control
from pbcal.scenarios.triplet import simulate_triplet_strip

from .band_runs import band_job, truth_of as band_truth
from .calibration_runs import field_job, truth_of as camera_truth
from .jitter_runs import AXES, CASES, PRIOR_SIGMA_PX, case_scene, jitter_series
from .montecarlo import prism_truth
from .prism import scene_job
from ..adjustment.keys import block_label, labelled
from ..builders.calibration import OAImage
from ..jobs.write import (Folder, write_calibration_job, write_jitter_job, write_orientation_job, write_product_job,
                          write_strip_job, write_truth, write_ventoux_job)


def _prism(folder: Folder, seed: int, view: str = "nadir", model: str = "K1", distribution: int = 1) -> str:
    job = scene_job(simulate_prism_scene(seed), view, model, distribution)
    path = write_orientation_job(folder, job, view, f"prism-{view}-{model}-seed{seed}")
    write_truth(folder, prism_truth(model, view, distribution)[1])
    return path


def _calibration(folder: Folder, seed: int, chips: bool = False, **_: object) -> str:
    """The calibration field's job; with `chips`, its observations to be measured on image
    chips (chips/, chips.csv; `pbcal measure chips.csv -o measured.csv`) instead of given."""
    fld = simulate_calibration_field(seed)
    job = field_job(fld)
    path = write_calibration_job(folder, job, f"prism-calibration{'-chips' if chips else ''}-seed{seed}",
                                 measured="measured.csv" if chips else None)
    if chips:
        write_field_chips(folder, fld, seed, min_side=min_chip_side)
    truth = camera_truth(fld)
    truth.update(_image_truth(fld.passes, job.images))
    write_truth(folder, truth)
    return path


def _image_truth(passes: Sequence[FieldPass], images: Sequence[OAImage]) -> dict[str, float]:
    """{label.name: truth} of the trajectory and attitude blocks of simulated calibration images."""
    truth = {}
    for p, im in zip(passes, images):
        for role, block in ((TRAJECTORY, im.trajectory), (ATTITUDE, im.attitude)):
            truth.update(labelled(block_label(role, im.name, len(images) > 1), block.names, p.truth[role]))
    return truth


def write_multispectral_job(folder: Folder, seed: int = 0) -> str:
    """The calibration job of the simulated PAN + 4-band field (scenarios.multispectral,
    graphs.experiments.band_runs.band_job: band alignment free, the PAN camera fixed at its calibration)
    with its truth.json; the band column in observations.csv, the bands in [sensor]."""
    bf = simulate_band_field(seed)
    job = band_job(bf)
    path = write_calibration_job(folder, job, f"multispectral-calibration-seed{seed}", sensor_definition(),
                                 "the simulated PAN + 4-band field (band alignment free)")
    truth = band_truth(bf)
    truth.update(_image_truth(bf.field.passes, job.images))
    write_truth(folder, truth)
    return path


def _strip(folder: Folder, seed: int, **_: object) -> str:
    return write_strip_job(folder, simulate_triplet_strip(seed), f"prism-triplet-strip-seed{seed}")


def _pleiades(folder: Folder, seed: int, **_: object) -> str:
    return write_product_job(folder, simulate_product_control(seed=seed), f"pleiades-2018-control-seed{seed}",
                             "PHRDIMAP_P1BP--2018122638935449CP.XML")


def _jitter(folder: Folder, seed: int, **_: object) -> str:
    """The staggered PRISM jitter scene (scenarios.jitter, 4000 lines) with the PRISM-like
    6.5 Hz jitter of `pbcal experiments jitter` (graphs.experiments.jitter_runs, case prism-6.5hz), its
    [images.jitter] that experiment's design (jitter_series: knots at the Nyquist spacing of
    the stated 8 Hz band / 2, the PSD of stationary sigma PRIOR_SIGMA_PX, roll and pitch).
    truth.json: the true knots (the least-squares spline of the injected jitter, every axis)
    and the nominal interior and CCDs of the simulation; the K1 trajectory and attitude have
    no exact truth (the polynomial model approximates the orbit and the orbital-frame attitude)."""
    case = CASES["prism-6.5hz"]
    jitter = case.jitter
    scene = case_scene(case, seed, 4000)
    series = jitter_series(scene, case.band_hz, PRIOR_SIGMA_PX * IFOV)
    table = {"knot_spacing_s": series.spline.spacing, "psd_rad2_per_hz": series.psd.level,
             "corner_hz": series.psd.corner_hz, "axes": list(AXES)}
    path = write_jitter_job(folder, scene, table, f"prism-jitter-6.5hz-seed{seed}")
    knots = series.spline.fit(lambda t: jitter.value(t)[0])
    truth = {}
    for k in range(series.spline.n_knots):
        truth.update(labelled(block_label(JITTER, "nadir", False, k), ANGLES, knots[k]))
    truth.update(labelled(block_label(INTERIOR, None, False), IOP_NAMES, scene.state[INTERIOR]))
    for i, values in enumerate(scene.state[CCD]):
        truth.update(labelled(block_label(CCD, None, False, i), CCD_NAMES, values))
    write_truth(folder, truth)
    return path


def _ventoux(folder: Folder, seed: int, **_: object) -> str:
    """The real Ventoux pair (scenarios.ventoux; jobs.write.write_ventoux_job): the right image
    with its 60-line bias, SRTM height priors. truth.json: the bias injected into the right
    RPC, a0 = -60 lines (L = a0 + p_L(X): the biased RPC's lines are 60 too large); the
    unbiased pair's own relative offset (a fraction of a pixel) is not known. `seed` is unused:
    the data are real."""
    from pbcal.factors.rpc_image import RPC_BIAS
    from pbcal.scenarios.ventoux import BIAS_LINES
    path = write_ventoux_job(folder)
    write_truth(folder, {f"{block_label(RPC_BIAS, 'right', True)}.a0": -BIAS_LINES})
    return path


# scenario -> writer(folder, seed, **options) -> path of job.toml; each also writes truth.json
SIMULATED_JOBS: dict[str, Callable[..., str]] = {"prism": _prism, "prism-calibration": _calibration, "strip": _strip, "pleiades": _pleiades,
                  "jitter": _jitter, "ventoux": _ventoux}
