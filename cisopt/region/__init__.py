"""The learned stability region: DNN1 impedance surrogate, DNN2 classifier.

The public API of the region layer. The region object and its metrics need
numpy only and load eagerly (importing this package also registers the
``dnn2`` label method); the training side (DNN1, DNN2, the pipeline) imports
torch on first use (PEP 562 module ``__getattr__``).
"""

from __future__ import annotations

from cisopt.lazy import lazy_attributes
from cisopt.region.certified import (
    CERTIFICATE_SCHEMA,
    Certificate,
    CertificateFileError,
    certify_region,
    default_certificate_path,
    load_default_certificate,
    merge_boxes,
    region_vs_certificate,
    sample_cells,
)
from cisopt.region.metrics import (
    average_precision,
    classification_report,
    pr_curve,
    roc_auc,
    roc_curve,
)
from cisopt.region.region import (
    ADAPTIVE_SCHEMA,
    REGION_KINDS,
    REGION_SCHEMA,
    GridAdaptiveRegion,
    RegionFileError,
    StabilityRegion,
    default_region_path,
    load_default_region,
    load_region,
    logit_of,
)
from cisopt.region.report import metrics_lines

#: Names imported on first use, and the submodule that holds each.
_LAZY = {
    "DNN1Config": "dnn1", "impedance_targets": "dnn1", "targets_to_impedance": "dnn1",
    "train_dnn1": "dnn1", "predict_impedance": "dnn1", "dnn1_gnc_labels": "dnn1",
    "det_closure_stable": "dnn1",
    "DNN2Config": "dnn2", "train_dnn2": "dnn2", "region_from_net": "dnn2",
    "StandardizedMLP": "nets", "ACTIVATIONS": "nets",
    "RegionTrainConfig": "pipeline", "train_region": "pipeline", "sample_domain": "pipeline",
    "boundary_samples": "pipeline", "evaluation_set": "pipeline", "falsify_tau": "pipeline",
    "LABEL_SOURCES": "pipeline", "ground_truth": "pipeline", "grid_set": "pipeline",
    "GRID_UNCERTAINTY": "pipeline", "train_adaptive_region": "pipeline",
}

__all__ = [
    "ADAPTIVE_SCHEMA",
    "CERTIFICATE_SCHEMA",
    "Certificate",
    "CertificateFileError",
    "certify_region",
    "default_certificate_path",
    "load_default_certificate",
    "merge_boxes",
    "region_vs_certificate",
    "sample_cells",
    "GridAdaptiveRegion",
    "REGION_KINDS",
    "REGION_SCHEMA",
    "RegionFileError",
    "StabilityRegion",
    "average_precision",
    "classification_report",
    "default_region_path",
    "load_default_region",
    "load_region",
    "logit_of",
    "metrics_lines",
    "pr_curve",
    "roc_auc",
    "roc_curve",
    *_LAZY,
]


__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, __all__, globals())
