"""Car-following events: loaders, synthetic generator, NGSIM extractor, splits."""

from .events import COLUMNS, DataError, EventSet, from_arrays, validate_event
from .loaders import ENV_VAR, load_mat, load_ngsim_dir, load_npy
from .splits import Splits, build_splits
from .synthetic import generate as generate_synthetic

__all__ = [
    "COLUMNS",
    "DataError",
    "EventSet",
    "from_arrays",
    "validate_event",
    "ENV_VAR",
    "load_mat",
    "load_npy",
    "load_ngsim_dir",
    "Splits",
    "build_splits",
    "generate_synthetic",
]
