"""Loaders for car-following event files: the pickle-free ``.npz`` format (``save_events``),
MATLAB cell arrays, and numpy object arrays (``.npy``, which need pickle to load).

The ``.npz`` event format (read with ``allow_pickle=False``, so loading one cannot run code):

- ``values``: float64 [sum of T_i, 4], columns gap, v, rel, v_lead; the events concatenated;
- ``offsets``: int64 [N + 1], event i is ``values[offsets[i]:offsets[i + 1]]``;
- ``names``: unicode string array [N] (optional).
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

import numpy as np
import scipy.io

from .events import DataError, EventSet, from_arrays, validate_event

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


_PICKLE_NOTED: set = set()


def _pickle_note(path: Path) -> None:
    """Say, once per file and process, that an object-array .npy file is being unpickled."""
    if path in _PICKLE_NOTED:
        return
    _PICKLE_NOTED.add(path)
    print(
        f"[eco_torchrl] note: {path.name}: a numpy object array, loaded with pickle (which can run code "
        f"from the file: load only files you trust; `python -m eco_torchrl.data convert` writes pickle-free .npz)",
        file=sys.stderr,
    )


def load_npy(path: str | os.PathLike) -> tuple[list[np.ndarray], list[str]]:
    """A numpy object array of (T, 4) arrays (needs pickle: a note says so), or a 3-D float array of
    equal-length events (no pickle)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    try:
        try:
            obj = np.load(path, allow_pickle=False)
        except ValueError as e:
            if "allow_pickle" not in str(e):
                raise
            _pickle_note(path)
            obj = np.load(path, allow_pickle=True)
    except Exception as e:
        raise DataError(f"{path}: unreadable numpy file ({type(e).__name__}: {e})") from None
    if obj.dtype != object and obj.ndim == 2:
        obj = obj[None]
    arrays = [np.asarray(e) for e in obj]
    return arrays, [f"{path.name}[{i}]" for i in range(len(arrays))]


def save_events(path: str | os.PathLike, arrays, names=None) -> Path:
    """Write events ((T_i, 4) arrays [gap, v, rel, v_lead]) to the pickle-free ``.npz`` format
    (see the module docstring), atomically. ``names``: one string per event, or None."""
    path = Path(path)
    if path.suffix != ".npz":
        raise DataError(f"{path}: the event format is .npz (values + offsets); name the file *.npz")
    arrays = [np.asarray(a, dtype=np.float64) for a in arrays]
    if not arrays:
        raise DataError(f"{path}: no events to write")
    for i, a in enumerate(arrays):
        if a.ndim != 2 or a.shape[1] != 4:
            raise DataError(f"{path}: event {i} must be a (T, 4) array [gap, v, rel, v_lead], got shape {a.shape}")
    out = {
        "values": np.concatenate(arrays, axis=0),
        "offsets": np.concatenate([[0], np.cumsum([len(a) for a in arrays])]).astype(np.int64),
    }
    if names is not None:
        names = [str(n) for n in names]
        if len(names) != len(arrays):
            raise DataError(f"{path}: {len(names)} names for {len(arrays)} events")
        out["names"] = np.array(names, dtype=np.str_)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez_compressed(f, **out)
    os.replace(tmp, path)
    return path


def load_npz(path: str | os.PathLike) -> tuple[list[np.ndarray], list[str]]:
    """Events from the pickle-free ``.npz`` format (``save_events``); a malformed file is a DataError
    naming it."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("values", "offsets") if k not in z.files]
            if missing:
                raise DataError(
                    f"{path}: not an event file: missing key(s) {missing} (keys: {z.files}); "
                    f"expected values [sum T_i, 4], offsets [N + 1] and optional names [N]"
                )
            values, offsets = z["values"], z["offsets"]
            names = z["names"] if "names" in z.files else None
    except DataError:
        raise
    except Exception as e:  # a pickled array (object dtype), a corrupt zip, ...
        raise DataError(f"{path}: unreadable .npz event file ({type(e).__name__}: {e})") from None
    if values.ndim != 2 or values.shape[1] != 4 or values.dtype.kind not in "fiu":
        raise DataError(
            f"{path}: values must be a numeric [sum T_i, 4] array [gap, v, rel, v_lead], "
            f"got {values.dtype} {values.shape}"
        )
    if offsets.ndim != 1 or offsets.dtype.kind not in "iu" or len(offsets) < 2:
        raise DataError(
            f"{path}: offsets must be an integer [N + 1] array (N >= 1), got {offsets.dtype} {offsets.shape}"
        )
    if offsets[0] != 0 or offsets[-1] != len(values) or (np.diff(offsets) <= 0).any():
        raise DataError(
            f"{path}: bad offsets: they must rise strictly from 0 to len(values) = {len(values)} "
            f"(got {offsets[0]} .. {offsets[-1]}, {int((np.diff(offsets) <= 0).sum())} non-increasing)"
        )
    n = len(offsets) - 1
    if names is not None and (names.shape != (n,) or names.dtype.kind != "U"):
        raise DataError(f"{path}: names must be a unicode string array [{n}], got {names.dtype} {names.shape}")
    arrays = [values[offsets[i] : offsets[i + 1]].astype(np.float64) for i in range(n)]
    labels = [f"{path.name}[{i}]" if names is None else f"{path.name}[{i}:{names[i]}]" for i in range(n)]
    return arrays, labels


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

    pool_a = [validate_event(a, n, min_length) for a, n in zip(pool_a, pool_n)]
    train_a, train_n, _ = dedup(pool_a, pool_n, seen)
    return {
        "test": from_arrays(test_a, test_n, src, min_length),
        "train": from_arrays(train_a, train_n, src, min_length),
    }


LOADERS = {".npz": load_npz, ".npy": load_npy, ".mat": load_mat}


def load_files(paths: list, min_length: int = 2) -> EventSet:
    """Events from any .npz (the pickle-free format, e.g. written by ``python -m eco_torchrl.data
    extract``), .npy (object array of (T, 4) arrays) or .mat files, exact duplicates removed."""
    if not paths:
        raise DataError("data.source=files needs data.files=[path, ...]")
    arrays, names = [], []
    for p in paths:
        p = Path(p).expanduser().resolve()
        if p.suffix not in LOADERS:
            raise DataError(f"{p}: unsupported file type (expected {', '.join(LOADERS)})")
        a, n = LOADERS[p.suffix](p)
        arrays += a
        names += n

    arrays = [validate_event(a, n, min_length) for a, n in zip(arrays, names)]
    arrays, names, _ = dedup(arrays, names)
    return from_arrays(arrays, names, "files:" + ",".join(str(Path(p)) for p in paths), min_length)
