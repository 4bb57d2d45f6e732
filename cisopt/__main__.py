"""``python -m cisopt``: the ``cisopt`` command."""

import sys

from cisopt.cli import main

sys.exit(main())
