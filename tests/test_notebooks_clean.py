"""The notebooks are stored without outputs and use the public API only."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))


def test_the_comparison_notebooks_exist():
    assert [p.stem for p in NOTEBOOKS] == ["01_stability_region", "02_projection_methods",
                                          "03_frequency_regulation", "04_benchmark_systems"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_stored_without_outputs_and_no_private_imports(path):
    nb = json.loads(path.read_text())
    for cell in nb["cells"]:
        if cell["cell_type"] != "code":
            continue
        assert cell.get("outputs", []) == [] and cell.get("execution_count") is None
        src = "".join(cell["source"])
        for line in src.splitlines():
            if line.startswith(("import ", "from ")):
                assert "._" not in line and " _" not in line.split("import")[-1], line
