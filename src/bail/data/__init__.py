"""The data layer (docs/design.md §4.1, 5): the Batch, its validation, HDF5 / npz / Minari I/O, and a
run's batch prepared for its environment."""

from bail.data.batch import Batch
from bail.data.io import load_batch, save_batch
from bail.data.minari_io import export_minari
from bail.data.prepare import IN_MEMORY, prepare_batch, shipped_batch_path
from bail.data.validate import validate_batch

__all__ = ["IN_MEMORY", "Batch", "export_minari", "load_batch", "prepare_batch", "save_batch", "shipped_batch_path",
           "validate_batch"]
