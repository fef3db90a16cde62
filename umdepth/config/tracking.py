"""The ``tracking`` section (MLflow); the client lives in :mod:`umdepth.tracking`."""

from __future__ import annotations

from dataclasses import dataclass

from umdepth.config.schema import spec

__all__ = ["TrackingConfig"]


@dataclass(frozen=True)
class TrackingConfig:
    enabled: bool = spec(True, doc="log runs to MLflow")
    experiment: str = spec("umdepth", doc="MLflow experiment name")
    uri: str | None = spec(None, doc="tracking URI; null = sqlite:///<repo>/mlflow.db (MLFLOW_TRACKING_URI wins)")
    log_model: bool = spec(True, doc="log each training run's model.pt and model.json as MLflow artifacts (weights/)")
    probe_timeout_s: float = spec(3.0, min=0.1, max=60.0, doc="timeout of the reachability probe of a remote server")
