"""The calibration service around `pbcal run` (issue 26): what a job submitted over the network
goes through before it is run. graphs.service.archive turns the zip or tar archive of a job's
folder into a job folder that reads only its own files (unpack_job, check_job_paths);
graphs.service.tokens holds the users' API tokens, hashed, with their roles."""

from .archive import ArchiveRefused, Limits, check_job_paths, unpack_job

__all__ = ["ArchiveRefused", "Limits", "check_job_paths", "unpack_job"]
