site_name: pbcal
docs_dir: docs
nav:
  - Home: README.md
  - Design: architecture.md
  - Conventions: conventions.md
  - Job-file reference: job-file.md
  - Python API tutorial: tutorial.md
  - Command line: cli.md
  - Measurement model: models.md
  - Statistics: statistics.md
  - "PRISM experiments": experiments-prism.md
  - "Jitter experiments": experiments-jitter.md
  - Known issues: known-issues.md
validation:
  # The pages link to the source files they describe (../factors/*.py, ../README.md): those
  # resolve in the repository, not in the built site. tests/test_docs.py checks every
  # relative link and #anchor of README.md and docs/*.md against the repository instead.
  not_found: info
  unrecognized_links: info
  anchors: warn
  omitted_files: warn
  absolute_links: warn
