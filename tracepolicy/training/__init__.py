"""Training: the dataset over HDF5 + trace sidecars, checkpoints, configs and the training loop.

LeRobot import/export lives in ``tracepolicy.training.lerobot_io`` (imported on demand: lerobot is heavy).
"""

from tracepolicy.training.augment import TraceAugmentation
from tracepolicy.training.checkpoint import (
    Checkpoint,
    load_checkpoint,
    load_policy,
    read_checkpoint_config,
    resolve_checkpoint,
    save_checkpoint,
)
from tracepolicy.training.dataset import BatchIndexSampler, DemoDataset

__all__ = [
    "BatchIndexSampler",
    "Checkpoint",
    "DemoDataset",
    "TraceAugmentation",
    "load_checkpoint",
    "load_policy",
    "read_checkpoint_config",
    "resolve_checkpoint",
    "save_checkpoint",
]
