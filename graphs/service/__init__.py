"""The calibration service around `pbcal run` (issue 26; docs/service.md): what a job submitted
over the network goes through and where it runs.

- archive: the zip or tar archive of a job's folder unpacked into a folder that reads only its
  own files (unpack_job, check_job_paths, unpack_folder);
- tokens: the users' API tokens, hashed, with their roles;
- jobs: the jobs database of the service (states, attempts);
- runner: one attempt of a job, ``pbcal run`` in a child process, as a Dask task;
- server: submit, validate, dispatch to Dask, follow, retry, recover (Service);
- app and dashboard: the HTTP interface on FastAPI and the dashboard page;
- client: ``pbcal submit``, ``pbcal status``, ``pbcal fetch`` over HTTP.
"""

from .archive import ArchiveRefused, Limits, check_job_paths, unpack_folder, unpack_job

__all__ = ["ArchiveRefused", "Limits", "check_job_paths", "unpack_folder", "unpack_job"]
