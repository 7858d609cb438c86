"""Learning and explaining: approximate NMPC, KPI monitors, symbolic formulas, SHAP.

Pure arrays in, arrays out; no database, web or jobs here. Estimators keep the
scikit-learn contract: `Forest` (approximate NMPC and KPI monitor),
`SequenceNet` (approximate NMPC, loss "mse" or "resafe"), `SymbolicRegressor`
(KPI formulas). `train` runs one training end to end.
"""

from exampc.learning.dataset import Dataset, DatasetError, Normalizer, Split, from_log, split_by_run
from exampc.learning.explain import Explanation, explain, tree_explainer
from exampc.learning.forest import Forest
from exampc.learning.metrics import KpiMetrics, TrajectoryMetrics, kpi_metrics, trajectory_metrics
from exampc.learning.monitor import (
    DomainCheck,
    DomainIndicator,
    lookahead_error,
    lookahead_features,
    lookahead_forecast,
)
from exampc.learning.net import SequenceNet
from exampc.learning.region import OperatingRegion, operating_region
from exampc.learning.serialize import dump_model, load_model, model_metadata, read_metadata
from exampc.learning.symbolic import Formula, SymbolicRegressor, julia_available
from exampc.learning.train import TrainResult, train

__all__ = [
    "Dataset",
    "DatasetError",
    "DomainCheck",
    "DomainIndicator",
    "Explanation",
    "Forest",
    "Formula",
    "KpiMetrics",
    "Normalizer",
    "OperatingRegion",
    "SequenceNet",
    "Split",
    "SymbolicRegressor",
    "TrainResult",
    "TrajectoryMetrics",
    "dump_model",
    "explain",
    "from_log",
    "julia_available",
    "kpi_metrics",
    "load_model",
    "lookahead_error",
    "lookahead_features",
    "lookahead_forecast",
    "model_metadata",
    "operating_region",
    "read_metadata",
    "split_by_run",
    "train",
    "trajectory_metrics",
    "tree_explainer",
]
