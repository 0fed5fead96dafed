"""Car-following events: loaders, synthetic generator, NGSIM extractor, splits."""

from .events import COLUMNS, DataError, EventSet, from_arrays, validate_event
from .loaders import (
    ENV_VAR,
    load_files,
    load_mat,
    load_ngsim_dir,
    load_npy,
    load_npz,
    save_events,
)
from .splits import AllEvents, Splits, build_splits, load_all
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
    "load_npz",
    "save_events",
    "load_files",
    "load_ngsim_dir",
    "Splits",
    "AllEvents",
    "build_splits",
    "load_all",
    "generate_synthetic",
]
