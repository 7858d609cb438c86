"""Trained models to bytes and back, with a JSON metadata header.

Layout of an artifact: MAGIC, an 8-byte big-endian header length, the JSON
header {"kind", "metadata"}, then the payload. Nets are a torch state_dict
saved to bytes and loaded with weights_only=True. Forests, symbolic models and
domain indicators are pickled: acceptable only because the store keeps
artifacts the service wrote itself; never load bytes from elsewhere.
"""

from __future__ import annotations

import io
import json
import pickle
import struct
from typing import Any

import numpy as np
import torch

from exampc.learning.dataset import Dataset, Normalizer
from exampc.learning.net import SequenceNet
from exampc.learning.plan import PlanSpace
from exampc.spline import SplineLayout

MAGIC = b"EXAMPC-MODEL-1\n"
PICKLED_KINDS = ("Forest", "MonitorForest", "SymbolicRegressor", "DomainIndicator")


class ArtifactError(ValueError):
    """Bytes that are not a model artifact written by this service."""


def model_metadata(data: Dataset, metrics: dict | None = None, **extra) -> dict[str, Any]:
    """The metadata that travels with a model: names, layout, bounds, metrics."""
    return {
        "target": data.target,
        "feature_names": list(data.feature_names),
        "output_names": list(data.output_names),
        "layout": data.layout.to_dict() if data.layout is not None else None,
        "variables": list(data.variables),
        "bounds": {k: _finite(b) for k, b in data.bounds.items()},
        "metrics": json_safe(metrics or {}),
        **extra,
    }


def json_safe(value):
    """JSON without NaN or inf (they become null), at any depth."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def _net_payload(model: SequenceNet) -> bytes:
    params = model.get_params()
    params["layout"] = None if model.layout is None else model.layout.to_dict()
    for key in ("lower", "upper"):
        params[key] = None if params[key] is None else [float(v) for v in params[key]]
    params["hidden"] = list(params["hidden"])
    params["plan"] = None if model.plan is None else model.plan.to_dict()
    state = {
        "params": params,
        "shape": [model.n_features_in_, model.n_outputs_],
        "net": model.net_.state_dict(),
        "norm": {
            name: [torch.as_tensor(norm.center_), torch.as_tensor(norm.scale_)]
            for name, norm in (("x_norm_", model.x_norm_), ("y_norm_", model.y_norm_))
        },
        "history": torch.as_tensor(model.history_),
    }
    buf = io.BytesIO()
    torch.save(state, buf)
    return buf.getvalue()


def _net_from(payload: bytes) -> SequenceNet:
    state = torch.load(io.BytesIO(payload), weights_only=True)
    params = dict(state["params"])
    if params["layout"] is not None:
        params["layout"] = SplineLayout.from_dict(params["layout"])
    params["hidden"] = tuple(params["hidden"])
    if params.get("plan") is not None:
        params["plan"] = PlanSpace.from_dict(params["plan"])
    model = SequenceNet(**params)
    for name, (center, scale) in state["norm"].items():
        norm = Normalizer()
        norm.center_, norm.scale_ = center.numpy(), scale.numpy()
        setattr(model, name, norm)
    n_in, n_out = state["shape"]
    model.net_ = model._build(n_in, n_out)
    model.net_.load_state_dict(state["net"])
    model.net_.eval()
    model.n_features_in_, model.n_outputs_ = n_in, n_out
    model.history_ = state["history"].numpy()
    return model


def dump_model(model, metadata: dict[str, Any] | None = None) -> bytes:
    """Artifact bytes of a fitted model and its metadata (JSON-able dict)."""
    kind = type(model).__name__
    if kind == "SequenceNet":
        payload = _net_payload(model)
    elif kind in PICKLED_KINDS:
        payload = pickle.dumps(model, protocol=pickle.HIGHEST_PROTOCOL)
    else:
        raise ArtifactError(f"cannot serialize a {kind}; known kinds: SequenceNet, {PICKLED_KINDS}")
    header = json.dumps({"kind": kind, "metadata": metadata or {}}, allow_nan=False).encode()
    return MAGIC + struct.pack(">Q", len(header)) + header + payload


def _split(blob: bytes) -> tuple[dict[str, Any], bytes]:
    if not blob.startswith(MAGIC):
        raise ArtifactError("not an ExAMPC model artifact (missing header)")
    start = len(MAGIC) + 8
    (size,) = struct.unpack(">Q", blob[len(MAGIC) : start])
    try:
        header = json.loads(blob[start : start + size])
    except json.JSONDecodeError as exc:
        raise ArtifactError(f"the artifact header is not JSON: {exc}") from exc
    return header, blob[start + size :]


def read_metadata(blob: bytes) -> dict[str, Any]:
    """The kind and metadata of an artifact, without loading the model."""
    header, _ = _split(blob)
    return {"kind": header["kind"], **header["metadata"]}


def load_model(blob: bytes) -> tuple[Any, dict[str, Any]]:
    """The model and its metadata from artifact bytes written by `dump_model`."""
    header, payload = _split(blob)
    kind = header["kind"]
    if kind == "SequenceNet":
        return _net_from(payload), header["metadata"]
    if kind in PICKLED_KINDS:
        return pickle.loads(payload), header["metadata"]
    raise ArtifactError(f"unknown model kind {kind!r} in the artifact")


def _finite(values) -> list:
    """JSON-safe floats: None for +-inf (unbounded)."""
    return [float(v) if np.isfinite(v) else None for v in values]
