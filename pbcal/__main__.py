import sys

from pbcal.graphs.cli import main

sys.exit(main())
