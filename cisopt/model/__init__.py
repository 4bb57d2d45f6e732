"""Physics: the converter-grid small-signal model and its ground truth.

The public API of the model layer; the layers above import from here (or
from :mod:`cisopt.model.plot` for figures), never from the submodules:

* parameters and presets: :class:`VSCParams`, :data:`SYSTEMS`,
  :class:`SystemPreset`, :func:`system_params`, :func:`system_of`;
* the model: :class:`GridFollowingVSC`, :class:`SteadyState`,
  :func:`as_operating_points`, the elements (outer loops, networks);
* the ground truth and its cross-checks: :func:`eigen_stability`, the dq
  impedance (:func:`impedance_analytic`, :func:`impedance_by_injection`,
  :func:`impedance_time_domain`), the generalized Nyquist criterion
  (:func:`gnc_full`, :func:`gnc_band`), :func:`label` and
  :data:`LABEL_METHODS`, the nonlinear :func:`simulate`;
* the network's steady-state circuit (:func:`solve_pcc_voltage`,
  :func:`grid_thevenin`, :class:`Thevenin`, :func:`operating_point`) and
  the ESS's operating limits and battery (:class:`OperatingLimits`);
* datasets and shapes: :func:`run_scan` and the scan files, :func:`slice_shape`.
"""

from cisopt.model.certify import CellCertifier, CellResult, Verdict, vertex_offsets
from cisopt.model.circuit import (
    Thevenin,
    as_impedance,
    grid_thevenin,
    operating_point,
    pcc_equation,
    solve_pcc_voltage,
)
from cisopt.model.elements import (
    CurrentReference,
    DCLink,
    Element,
    InductiveGrid,
    LCLNetwork,
    Network,
    OuterLoop,
    OuterPQ,
    make_network,
    make_outer_loop,
)
from cisopt.model.estimate import GridEstimate, GridEstimator
from cisopt.model.gnc import (
    DEFAULT_FULL_FREQS,
    PAPER_BAND_FREQS,
    GNCResult,
    count_ray_crossings,
    eigenloci,
    gnc_band,
    gnc_full,
    loop_from_impedance,
)
from cisopt.model.impedance import (
    TimeDomainImpedance,
    admittance_analytic,
    grid_impedance,
    impedance_analytic,
    impedance_by_injection,
    impedance_time_domain,
)
from cisopt.model.labels import LABEL_METHODS, LabelMethod, LabelResult, label
from cisopt.model.limits import OperatingLimits
from cisopt.model.params import FeedForward, PLLInput, VSCParams
from cisopt.model.scan import (
    GRID_PRESETS,
    IMPEDANCE_METHODS,
    SCAN_SCHEMA,
    AxisRange,
    ScanGrid,
    ScanResult,
    get_grid,
    load_scan,
    run_scan,
    save_scan,
    scan_config,
)
from cisopt.model.shape import SliceShape, mask_shape, slice_shape
from cisopt.model.simulate import SimulationResult, envelope_rate, simulate
from cisopt.model.stability import EigenResult, eigen_stability
from cisopt.model.systems import (
    DEFAULT_SYSTEM,
    SYSTEMS,
    SystemPreset,
    system_names,
    system_of,
    system_params,
)
from cisopt.model.timedomain import DELAY_FRAMES, StationaryResult, simulate_stationary
from cisopt.model.uncertainty import (
    DEFAULT_GRID_SET,
    GridSet,
    GroundTruth,
    RequirementResult,
    StabilityRequirement,
    min_damping,
)
from cisopt.model.vsc import (
    J2,
    GridFollowingVSC,
    SteadyState,
    as_operating_points,
    pade_realization,
)

__all__ = [
    "AxisRange", "CurrentReference", "DEFAULT_GRID_SET", "GridSet", "GroundTruth",
    "GridEstimate", "GridEstimator",
    "RequirementResult", "StabilityRequirement", "min_damping", "DCLink",
    "DEFAULT_FULL_FREQS", "DEFAULT_SYSTEM",
    "EigenResult", "Element", "FeedForward", "GNCResult", "GRID_PRESETS", "GridFollowingVSC",
    "IMPEDANCE_METHODS", "InductiveGrid", "J2", "LABEL_METHODS", "LCLNetwork", "LabelMethod",
    "LabelResult", "Network", "OperatingLimits", "OuterLoop", "OuterPQ", "PAPER_BAND_FREQS",
    "PLLInput", "SCAN_SCHEMA", "SYSTEMS", "ScanGrid", "ScanResult", "SimulationResult",
    "SliceShape", "SteadyState", "SystemPreset", "Thevenin", "TimeDomainImpedance",
    "VSCParams", "admittance_analytic", "as_impedance", "as_operating_points",
    "count_ray_crossings", "eigen_stability", "eigenloci", "get_grid", "gnc_band", "gnc_full",
    "grid_impedance", "grid_thevenin", "impedance_analytic", "impedance_by_injection",
    "impedance_time_domain", "label", "load_scan", "loop_from_impedance", "make_network",
    "make_outer_loop", "mask_shape", "operating_point", "pade_realization", "pcc_equation",
    "run_scan", "save_scan", "scan_config", "simulate", "slice_shape", "solve_pcc_voltage",
    "system_names", "system_of", "system_params",
    "CellCertifier", "CellResult", "Verdict", "vertex_offsets", "DELAY_FRAMES", "StationaryResult",
    "simulate_stationary", "envelope_rate",
]
