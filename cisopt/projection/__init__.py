"""Projection into the admissible set A(t) = A_stab(t) ∩ A_op(t): one interface, six methods.

The public API of the projection layer: the contract (:class:`Projector`,
:class:`ProjectionResult`, :class:`Status`, :class:`Guarantee`,
:class:`Bounds`, :class:`OperatingLimits`), the registry
(:data:`PROJECTORS`, :func:`make_projector`, :func:`register_projector`),
the built-in methods, the independent reference search and the projection
benchmark.
"""

from cisopt.model import OperatingLimits
from cisopt.projection.base import (
    CHECK_TOL,
    CURRENT_MARGIN,
    EXACT_TOL,
    LOGIT_MARGIN,
    Bounds,
    Guarantee,
    HookResult,
    PointSolution,
    PointwiseProjector,
    ProjectionResult,
    Projector,
    Status,
)
from cisopt.projection.bisection import BisectionProjector
from cisopt.projection.certified import (
    CertifiedGate,
    CertifiedProjector,
    GatedBisection,
    GatedNlp,
    GatedQp,
    nearest_in_rectangles,
)
from cisopt.projection.grid_bench import bench_grid, format_grid_table, grid_rows_as_dicts
from cisopt.projection.nlp import NLPProjector
from cisopt.projection.oracle import OracleProjector
from cisopt.projection.qp import QPProjector
from cisopt.projection.reference import dense_polar_projection
from cisopt.projection.registry import PROJECTORS, make_projector, register_projector
from cisopt.projection.safety_layer import SafetyLayerProjector
from cisopt.projection.simple import LimitsProjector, NoFilter

for _cls in (BisectionProjector, NLPProjector, QPProjector, LimitsProjector, OracleProjector,
             NoFilter, CertifiedProjector, GatedBisection, GatedNlp, GatedQp,
             SafetyLayerProjector):
    PROJECTORS.register(_cls.name, _cls)
del _cls
PROJECTORS.seal_builtins()

from cisopt.projection.bench import (  # noqa: E402 - reads the registry filled above
    PAPER_ROW,
    SLICE_CANDIDATES,
    SLICE_METHODS,
    BenchRow,
    CFilterRow,
    Dnn2Cost,
    bench_c_filter,
    bench_projection,
    dnn2_cost,
    exact_distances,
    format_c_row,
    format_table,
    is_solver_failure,
    rows_to_dicts,
    slice_projections,
)
from cisopt.projection.export_c import (  # noqa: E402
    NETWORK_FORMS,
    CExport,
    compile_c,
    export_c,
    find_c_compiler,
    run_c,
    time_c,
)

__all__ = [
    "CExport",
    "CFilterRow",
    "Dnn2Cost",
    "NETWORK_FORMS",
    "PAPER_ROW",
    "bench_c_filter",
    "compile_c",
    "dnn2_cost",
    "export_c",
    "find_c_compiler",
    "format_c_row",
    "is_solver_failure",
    "run_c",
    "time_c",
    "CHECK_TOL",
    "CURRENT_MARGIN",
    "EXACT_TOL",
    "LOGIT_MARGIN",
    "BisectionProjector",
    "CertifiedGate",
    "CertifiedProjector",
    "GatedBisection",
    "GatedNlp",
    "GatedQp",
    "nearest_in_rectangles",
    "Bounds",
    "Guarantee",
    "HookResult",
    "LimitsProjector",
    "NLPProjector",
    "NoFilter",
    "OperatingLimits",
    "OracleProjector",
    "PROJECTORS",
    "SLICE_CANDIDATES",
    "SLICE_METHODS",
    "PointSolution",
    "PointwiseProjector",
    "BenchRow",
    "ProjectionResult",
    "Projector",
    "QPProjector",
    "SafetyLayerProjector",
    "Status",
    "bench_grid",
    "bench_projection",
    "format_grid_table",
    "grid_rows_as_dicts",
    "dense_polar_projection",
    "exact_distances",
    "format_table",
    "make_projector",
    "register_projector",
    "rows_to_dicts",
    "slice_projections",
]
