"""``python -m pbcal.graphs.cli``: the pbcal command line."""

import sys

from . import main

sys.exit(main())
