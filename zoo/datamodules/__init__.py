"""The shared DataModule, the batch contract and the dataset format."""

from zoo.datamodules.contract import BATCH_SHAPES, DROPPABLE, MODALITIES, validate_batch
from zoo.datamodules.normalization import SensorNormalizer
from zoo.datamodules.peg_insertion import PegInsertionDataModule

__all__ = ["BATCH_SHAPES", "DROPPABLE", "MODALITIES", "PegInsertionDataModule", "SensorNormalizer", "validate_batch"]
