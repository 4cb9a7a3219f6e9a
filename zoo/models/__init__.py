"""The model zoo: CCM (+ ablations) and MFM behind one fusion interface.

``build_model(name, fusion)`` makes a fresh LightningModule, ``load_model(path)`` loads one from a
checkpoint, ``list_models()`` gives the valid names.
"""

from zoo.models.registry import (
    MODELS,
    CheckpointError,
    build_model,
    list_fusions,
    list_models,
    load_model,
)

__all__ = ["MODELS", "CheckpointError", "build_model", "list_fusions", "list_models", "load_model"]
