"""The run report: figures and report.md from a run directory (``blacklion report RUN_DIR``).

See README.md in this folder and docs/flatsat.md."""
