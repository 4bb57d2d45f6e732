"""Physics: the converter-grid small-signal model and its ground truth."""

from cisopt.model.params import VSCParams
from cisopt.model.systems import SYSTEMS, system_params
from cisopt.model.vsc import GridFollowingVSC, SteadyState, as_operating_points

__all__ = [
    "VSCParams",
    "GridFollowingVSC",
    "SteadyState",
    "as_operating_points",
    "SYSTEMS",
    "system_params",
]
