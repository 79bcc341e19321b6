site_name: pbcal
docs_dir: docs
nav:
  - Home: README.md
  - Design: architecture.md
  - Conventions: conventions.md
  - Job-file reference: job-file.md
  - Python API tutorial: tutorial.md
  - Command line: cli.md
  - Calibration service: service.md
  - Measurement model: models.md
  - Statistics: statistics.md
  - "PRISM experiments": experiments-prism.md
  - "Jitter experiments": experiments-jitter.md
  - Known issues: known-issues.md
validation:
  # Every link must resolve in the built site: the pages name the repository's source files
  # as code (`graphs/adjustment/schur.py`), not as links out of docs/, which the site does
  # not hold. tests/test_docs.py builds it with --strict and also checks every relative link
  # and #anchor of README.md and docs/*.md against the repository.
  not_found: warn
  unrecognized_links: warn
  anchors: warn
  omitted_files: warn
  absolute_links: warn
