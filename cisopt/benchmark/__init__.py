"""`cisopt compare`: every controller and safety filter on the same seeded scenarios.

The benchmark layer, one module per concern:

==================  ===========================================================
module              holds
==================  ===========================================================
``controllers``     :class:`ControllerSpec`, the :data:`CONTROLLERS` registry
                    (entry-point group ``cisopt.controllers``), policy files
``config``          :class:`CompareConfig` (keywords or TOML), :data:`QUICK`
``runner``          :func:`run_cell` (one controller, one episode), :func:`compare`
``counterfactual``  :func:`counterfactual`: every projector on one reference's
                    raw actions at its states (``cisopt compare-projectors``)
``summary``         :func:`summarize`, :func:`comparable_rows`, the Markdown table
``output``          :class:`CompareResult` and the files it writes
``evidence``        the data behind the figures (labels, projections, simulations)
``figures``         the figures: take results and draw
==================  ===========================================================

:func:`compare` runs each (controller, episode) cell on a serial, joblib or
Ray backend and returns a :class:`CompareResult`: one tidy row per
(controller, episode, step), the per-controller summary and the within-step
frequency traces of the first episode. :meth:`CompareResult.save` writes
``results.csv``, ``summary.csv``, ``summary.json``, ``manifest.json`` and
the figures.
"""

from cisopt.benchmark.config import (
    CROSS_AGENTS,
    CROSS_FILTERS,
    DEFAULT_CONTROLLERS,
    QUICK,
    SEED_DESIGNS,
    CompareConfig,
    crossed_controllers,
    system_and_region,
    with_overrides,
)
from cisopt.benchmark.controllers import (
    CONTROLLERS,
    ControllerSpec,
    agent_location,
    make_controller,
    policy_path,
)
from cisopt.benchmark.counterfactual import (
    DEFAULT_PROJECTORS,
    DISAGREEMENT_TOL,
    QUICK_COUNTERFACTUAL,
    CounterfactualResult,
    counterfactual,
)
from cisopt.benchmark.output import CompareResult
from cisopt.benchmark.runner import compare, run_cell
from cisopt.benchmark.summary import (
    CSV_COLUMNS,
    TIMING_COLUMNS,
    comparable_rows,
    cross_table,
    differences,
    differences_table,
    markdown_table,
    summarize,
)

__all__ = [
    "CONTROLLERS",
    "CROSS_AGENTS",
    "CROSS_FILTERS",
    "SEED_DESIGNS",
    "agent_location",
    "cross_table",
    "crossed_controllers",
    "differences",
    "differences_table",
    "CSV_COLUMNS",
    "CompareConfig",
    "CompareResult",
    "CounterfactualResult",
    "ControllerSpec",
    "DEFAULT_CONTROLLERS",
    "DEFAULT_PROJECTORS",
    "DISAGREEMENT_TOL",
    "QUICK",
    "QUICK_COUNTERFACTUAL",
    "TIMING_COLUMNS",
    "comparable_rows",
    "compare",
    "counterfactual",
    "make_controller",
    "markdown_table",
    "policy_path",
    "run_cell",
    "summarize",
    "system_and_region",
    "with_overrides",
]
