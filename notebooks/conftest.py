"""Run the notebooks with quick sizes and write their files to a temporary folder."""

from __future__ import annotations

import os
import tempfile

os.environ.setdefault("CISOPT_QUICK", "1")
os.environ.setdefault("CISOPT_NOTEBOOK_OUT", tempfile.mkdtemp(prefix="cisopt-notebooks-"))
os.environ.setdefault("MPLBACKEND", "Agg")
