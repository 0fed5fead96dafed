"""One in-memory form for every event source: padded [N, T_max] tensors in a TensorDict."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict

from ..params import EcoError
from ..physics.metrics import valid_mask

COLUMNS = ("gap", "v", "rel", "v_lead")  # the (T, 4) column order of the NGSIM files
DATA_DT = 0.1  # s, the sampling step of every event file
# A lead-position jump: where the recorded gap departs from the data convention
# gap[t] = gap[t-1] + dt * rel[t] by more than this (m), the leader changed (a cut-in makes
# the gap drop, a cut-out makes it grow). NGSIM's residual is below 2e-4 m.
LEAD_JUMP_MIN = 1.0


class DataError(EcoError, ValueError):
    """Bad or missing car-following data; the message names the file, event or key."""


@dataclass
class EventSet:
    """N car-following events at 10 Hz.

    ``td`` has batch size [N] and keys ``gap``, ``v``, ``rel``, ``v_lead`` ([N, T_max],
    float64, padded with each event's last row), ``length`` ([N], int64) and
    ``event_id`` ([N], int64: position in ``names``) and ``lead_jump`` ([N, T_max]: the jump of
    the gap at step t that the lead's speed does not explain, a cut-in or cut-out; 0 elsewhere,
    see ``LEAD_JUMP_MIN``).  ``names`` are stable
    human-readable ids such as ``zhu2020_testSet.mat[17]``; ``source`` says
    which data it is (``ngsim:<dir>`` or ``synthetic(seed=..)``).
    """

    td: TensorDict
    names: list[str]
    source: str

    def __len__(self) -> int:
        return self.td.batch_size[0]

    @property
    def length(self) -> torch.Tensor:
        return self.td["length"]

    @property
    def n_steps(self) -> int:
        return int(self.length.sum())

    def valid_mask(self, T: int | None = None) -> torch.Tensor:
        """[N, T] mask of the recorded states (t < length)."""
        T = self.td["v"].shape[1] if T is None else T
        return valid_mask(self.length, T)

    @property
    def has_lead_jumps(self) -> bool:
        return bool((self.td["lead_jump"] != 0).any())

    def subset(self, idx) -> "EventSet":
        idx = torch.as_tensor(idx, dtype=torch.long)
        if idx.numel() == 0:
            raise DataError(f"empty subset of {self.source}")
        td = self.td[idx]
        tmax = int(td["length"].max())
        td = td.apply(lambda x: x[:, :tmax] if x.ndim == 2 else x, batch_size=td.batch_size)
        return EventSet(td, [self.names[i] for i in idx.tolist()], self.source)

    def arrays(self) -> list[np.ndarray]:
        """Back to a list of (T, 4) float64 arrays."""
        out = []
        stack = torch.stack([self.td[k] for k in COLUMNS], dim=-1).numpy()
        for i, L in enumerate(self.length.tolist()):
            out.append(stack[i, :L].copy())
        return out

    def human_accel(self, dt: float = 0.1) -> torch.Tensor:
        """Recorded follower acceleration a_t = (v_{t+1} - v_t)/dt, [N, T] (0 at and past the last step)."""
        v = self.td["v"]
        a = torch.zeros_like(v)
        a[:, :-1] = (v[:, 1:] - v[:, :-1]) / dt
        return torch.where(valid_mask(self.length - 1, v.shape[1]), a, torch.zeros_like(a))

    def initial_accel(self, dt: float = 0.1) -> torch.Tensor:
        """[N] the acceleration before step 0 (the env's a_prev at t = 0, which the first jerk reads): the
        recorded follower's first acceleration."""
        return self.human_accel(dt)[:, 0]


def validate_event(arr, where: str, min_length: int = 2) -> np.ndarray:
    """Check one event and return it as a float64 (T, 4) array, or raise DataError naming ``where``."""
    try:
        arr = np.asarray(arr, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DataError(f"{where}: not a numeric array ({e})") from None
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise DataError(f"{where}: expected a (T, 4) array [gap, v, rel, v_lead], got shape {arr.shape}")
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise DataError(f"{where}: NaN or inf at step {bad[0]}, column {COLUMNS[bad[1]]}")
    for col in (1, 3):
        if (arr[:, col] < 0).any():
            t = int(np.argmax(arr[:, col] < 0))
            raise DataError(f"{where}: negative {COLUMNS[col]} {arr[t, col]:.3f} m/s at step {t}")
    if arr.shape[0] < min_length:
        raise DataError(f"{where}: {arr.shape[0]} steps, shorter than the configured minimum {min_length}")
    return arr


def from_arrays(arrays, names, source: str, min_length: int = 2) -> EventSet:
    """Validate every event first, then pack them (nothing half-loaded)."""
    arrays = list(arrays)
    names = list(names)
    if not arrays:
        raise DataError(f"{source}: no events")
    checked = [validate_event(a, n, min_length) for a, n in zip(arrays, names, strict=True)]
    N = len(checked)
    lengths = np.array([a.shape[0] for a in checked])
    T = int(lengths.max())
    buf = np.empty((N, T, 4))
    for i, a in enumerate(checked):
        buf[i, : len(a)] = a
        buf[i, len(a) :] = a[-1]
    t = torch.from_numpy(buf)
    td = TensorDict(
        {k: t[..., j].contiguous() for j, k in enumerate(COLUMNS)},
        batch_size=[N],
    )
    td["length"] = torch.from_numpy(lengths).long()
    td["event_id"] = torch.arange(N)
    td["lead_jump"] = lead_jumps(td["gap"], td["rel"], td["length"])
    return EventSet(td, names, source)


def lead_jumps(gap: torch.Tensor, rel: torch.Tensor, length: torch.Tensor, dt: float = DATA_DT) -> torch.Tensor:
    """[N, T]: gap[t] - gap[t-1] - dt rel[t] where it exceeds ``LEAD_JUMP_MIN`` in size (t < length), else 0."""
    res = torch.zeros_like(gap)
    res[:, 1:] = gap[:, 1:] - gap[:, :-1] - dt * rel[:, 1:]
    keep = (res.abs() > LEAD_JUMP_MIN) & valid_mask(length, gap.shape[1])
    return res.masked_fill_(~keep, 0.0)


def concat(sets: list[EventSet], source: str | None = None) -> EventSet:
    arrays, names = [], []
    for s in sets:
        arrays += s.arrays()
        names += s.names
    return from_arrays(arrays, names, source or "+".join(s.source for s in sets))


def stack(sets: list[EventSet]) -> tuple[EventSet, list[tuple[int, int]]]:
    """The events of ``sets`` as one set, to drive them in one env batch: each set's rows in order, every
    [N, T] column padded to the longest set's T with each event's last value (``lead_jump`` with 0, as
    ``EventSet`` pads), ``event_id`` offset into the joined ``names``; and each set's row span (start,
    stop)."""
    T = max(s.td["v"].shape[1] for s in sets)
    parts, names, spans, n = [], [], [], 0
    for s in sets:
        cols = {}
        for k, x in s.td.items():
            if x.ndim == 2 and x.shape[1] < T:
                fill = torch.zeros_like(x[:, :1]) if k == "lead_jump" else x[:, -1:]
                x = torch.cat([x, fill.expand(-1, T - x.shape[1])], 1)
            cols[k] = x + len(names) if k == "event_id" else x
        parts.append(TensorDict(cols, batch_size=[len(s)]))
        spans.append((n, n + len(s)))
        names += s.names
        n += len(s)
    return EventSet(torch.cat(parts), names, "+".join(dict.fromkeys(s.source for s in sets))), spans
