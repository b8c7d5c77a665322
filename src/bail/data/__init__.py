"""The data layer (docs/design.md §4.1, 5): the Batch, its validation, and HDF5 / npz / Minari I/O."""

from bail.data.batch import Batch
from bail.data.io import load_batch, save_batch
from bail.data.minari_io import export_minari
from bail.data.validate import validate_batch

__all__ = ["Batch", "load_batch", "save_batch", "validate_batch", "export_minari"]
