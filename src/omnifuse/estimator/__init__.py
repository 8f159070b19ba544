"""The estimator: filter core (pure), measurement models, and the one pipeline shared by replay and live."""

from omnifuse.estimator.pipeline import Estimate, Pipeline

__all__ = ["Estimate", "Pipeline"]
