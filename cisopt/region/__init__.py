"""The learned stability region: DNN1 impedance surrogate, DNN2 classifier."""

from cisopt.region.region import (
    REGION_SCHEMA,
    RegionFileError,
    StabilityRegion,
    default_region_path,
    load_default_region,
)

__all__ = [
    "REGION_SCHEMA",
    "RegionFileError",
    "StabilityRegion",
    "default_region_path",
    "load_default_region",
]
