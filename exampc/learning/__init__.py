"""Learning and explaining: approximate NMPC, KPI monitors, symbolic formulas, SHAP.

Pure arrays in, arrays out; no database, web or jobs here. Estimators keep the
scikit-learn contract: `Forest` (approximate NMPC),
`SequenceNet` (approximate NMPC, loss "mse" or "resafe"), `MonitorForest`
(KPI monitor, solve times and iterations in log space) with `OverBudget` (the
chance of missing the solve budget), `SymbolicRegressor` (KPI formulas).
`exampc.learning.train.train` runs one training end to end;
`exampc.learning.explain.explain` gives SHAP values. Those two are not
re-exported here: a submodule of the same name, once imported, would shadow them.
"""

# Submodules load on first use: `import exampc.learning.monitor` must not pull in torch and shap.
_SOURCES = {
    "Dataset": "dataset",
    "DatasetError": "dataset",
    "DomainCheck": "monitor",
    "DomainIndicator": "monitor",
    "Explanation": "explain",
    "Forest": "forest",
    "Formula": "symbolic",
    "MonitorForest": "monitor",
    "OverBudget": "monitor",
    "KpiMetrics": "metrics",
    "Normalizer": "dataset",
    "OperatingRegion": "region",
    "SequenceNet": "net",
    "Split": "dataset",
    "SymbolicRegressor": "symbolic",
    "TrainResult": "train",
    "TrajectoryMetrics": "metrics",
    "dump_model": "serialize",
    "from_log": "dataset",
    "julia_available": "symbolic",
    "kpi_metrics": "metrics",
    "load_model": "serialize",
    "lookahead_error": "monitor",
    "lookahead_features": "monitor",
    "lookahead_forecast": "monitor",
    "model_metadata": "serialize",
    "operating_region": "region",
    "over_budget_probability": "monitor",
    "previous_kpi_features": "monitor",
    "read_metadata": "serialize",
    "split_by_run": "dataset",
    "trajectory_metrics": "metrics",
    "tree_explainer": "explain",
}

ALGOS = ("forest", "net-mse", "net-resafe", "symbolic")
TARGETS = ("trajectory", "kpi")
DEFAULT_TREES = 20  # of a forest
DEFAULT_EPOCHS = 200  # of a net


def __getattr__(name: str):
    if name not in _SOURCES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from importlib import import_module

    return getattr(import_module(f"{__name__}.{_SOURCES[name]}"), name)


__all__ = [
    "ALGOS",
    "DEFAULT_EPOCHS",
    "DEFAULT_TREES",
    "TARGETS",
    "Dataset",
    "DatasetError",
    "DomainCheck",
    "DomainIndicator",
    "Explanation",
    "Forest",
    "Formula",
    "KpiMetrics",
    "MonitorForest",
    "Normalizer",
    "OperatingRegion",
    "OverBudget",
    "SequenceNet",
    "Split",
    "SymbolicRegressor",
    "TrainResult",
    "TrajectoryMetrics",
    "dump_model",
    "from_log",
    "julia_available",
    "kpi_metrics",
    "load_model",
    "lookahead_error",
    "lookahead_features",
    "lookahead_forecast",
    "model_metadata",
    "operating_region",
    "over_budget_probability",
    "previous_kpi_features",
    "read_metadata",
    "split_by_run",
    "trajectory_metrics",
    "tree_explainer",
]
