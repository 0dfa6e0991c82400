"""``python -m blacklion.report RUN_DIR`` (the same as ``blacklion report RUN_DIR``)."""

import sys

from blacklion.report.cli import main

sys.exit(main())
