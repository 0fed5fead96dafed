"""Loaders for the NGSIM car-following files: MATLAB cell arrays and numpy object arrays."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

from .events import DataError, EventSet, from_arrays

ENV_VAR = "ECO_TORCHRL_DATA"
PAPER_TEST_FILE = "zhu2020_testSet.mat"
PAPER_TEST_KEY = "validationData"
POOL_FILES = ("transfollower_test_NGSIM.npy", "transfollower_val_NGSIM.npy")


def _missing_dir_message(path: Path) -> str:
    return (
        f"NGSIM data directory not found: {path}\n"
        f"  Point at the data with the environment variable {ENV_VAR}=/path/to/ngsim "
        f"or the config key data.dir=/path/to/ngsim (it must hold {PAPER_TEST_FILE} and {', '.join(POOL_FILES)}).\n"
        f"  Without the real data, use the embedded synthetic events: data=synthetic"
    )


def resolve_data_dir(path: str | os.PathLike | None) -> Path:
    if path in (None, ""):
        path = os.environ.get(ENV_VAR)
        if not path:
            raise DataError(_missing_dir_message(Path("<unset>")))
    p = Path(path).expanduser().resolve()
    if not p.is_dir():
        raise DataError(_missing_dir_message(p))
    return p


def load_mat(path: str | os.PathLike, key: str = PAPER_TEST_KEY) -> tuple[list[np.ndarray], list[str]]:
    """A MATLAB v5 file whose ``key`` is an (N, 1) cell of (T, 4) arrays."""
    import scipy.io

    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    try:
        m = scipy.io.loadmat(path)
    except Exception as e:  # scipy raises several types on corrupt input
        raise DataError(f"{path}: unreadable MATLAB file ({type(e).__name__}: {e})") from None
    if key not in m:
        keys = [k for k in m if not k.startswith("__")]
        raise DataError(f"{path}: key '{key}' not found (keys: {keys})")
    cell = np.asarray(m[key], dtype=object).reshape(-1)
    arrays = [np.asarray(c) for c in cell]
    return arrays, [f"{path.name}[{i}]" for i in range(len(arrays))]


def load_npy(path: str | os.PathLike) -> tuple[list[np.ndarray], list[str]]:
    """A numpy object array of (T, 4) arrays (or a 3-D float array of equal-length events)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    try:
        obj = np.load(path, allow_pickle=True)
    except Exception as e:
        raise DataError(f"{path}: unreadable numpy file ({type(e).__name__}: {e})") from None
    if obj.dtype != object and obj.ndim == 2:
        obj = obj[None]
    arrays = [np.asarray(e) for e in obj]
    return arrays, [f"{path.name}[{i}]" for i in range(len(arrays))]


def event_key(arr: np.ndarray) -> bytes:
    """Identity for exact-duplicate removal: shape + float64 bytes."""
    a = np.ascontiguousarray(np.asarray(arr, dtype=np.float64))
    return hashlib.sha1(repr(a.shape).encode() + a.tobytes()).digest()


def dedup(arrays, names, seen: set | None = None):
    """Drop exact duplicates (also of anything in ``seen``), keeping the first occurrence."""
    seen = set() if seen is None else set(seen)
    out_a, out_n = [], []
    for a, n in zip(arrays, names):
        k = event_key(a)
        if k in seen:
            continue
        seen.add(k)
        out_a.append(a)
        out_n.append(n)
    return out_a, out_n, seen


def load_ngsim_dir(path=None, min_length: int = 2) -> dict[str, EventSet]:
    """The paper's pools: ``test`` (403 events of the MATLAB file) and ``train`` (290 unique others).

    Every file is read and every event validated before anything is returned.
    """
    d = resolve_data_dir(path)
    src = f"ngsim:{d}"
    test_a, test_n = load_mat(d / PAPER_TEST_FILE)
    test_a, test_n, seen = dedup(test_a, test_n)
    pool_a, pool_n = [], []
    for f in POOL_FILES:
        a, n = load_npy(d / f)
        pool_a += a
        pool_n += n
    # validate before dedup so a corrupt event is reported even if it duplicates one
    from .events import validate_event

    pool_a = [validate_event(a, n, min_length) for a, n in zip(pool_a, pool_n)]
    train_a, train_n, _ = dedup(pool_a, pool_n, seen)
    return {
        "test": from_arrays(test_a, test_n, src, min_length),
        "train": from_arrays(train_a, train_n, src, min_length),
    }


def load_files(paths: list, min_length: int = 2) -> EventSet:
    """Events from any .npy (object array of (T, 4) arrays, e.g. written by
    ``python -m eco_torchrl.data extract``) or .mat files, exact duplicates removed."""
    if not paths:
        raise DataError("data.source=files needs data.files=[path, ...]")
    arrays, names = [], []
    for p in paths:
        p = Path(p).expanduser().resolve()
        if p.suffix == ".mat":
            a, n = load_mat(p)
        elif p.suffix == ".npy":
            a, n = load_npy(p)
        else:
            raise DataError(f"{p}: unsupported file type (expected .npy or .mat)")
        arrays += a
        names += n
    from .events import validate_event

    arrays = [validate_event(a, n, min_length) for a, n in zip(arrays, names)]
    arrays, names, _ = dedup(arrays, names)
    return from_arrays(arrays, names, "files:" + ",".join(str(Path(p)) for p in paths), min_length)
