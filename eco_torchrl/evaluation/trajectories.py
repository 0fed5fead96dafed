"""``trajectories.npz``: the raw trajectories of an evaluation, every model row and every position of
its string, pickle-free (``np.load(path, allow_pickle=False)`` reads it), for users' own plots and checks.

Layout (N events, T steps, P = 1 + the cars behind; docs/config_and_files.md):

- ``names`` [N] unicode: the event names; ``dt`` []: the step (s); ``models`` [M] unicode: the rows;
- ``leader/v`` [N, T] (m/s) and ``leader/x`` [N, T] (m): the recorded leader;
- per row ``<model>/v``, ``<model>/accel`` (the realised acceleration, applied from t to t+1), ``<model>/gap``
  (the net gap to the car ahead) and ``<model>/x`` [N, P, T] float32, position 0 the row's own car;
  ``<model>/length`` [N, P] int64: each car's recorded states (a controlled car's collision ends the event
  there for it and every car behind it).

Positions (m): the leader's is the trapezoid of its recorded speeds from the first car's initial gap, so
that every row's own car starts at x = 0; each car is at its car ahead's x minus its gap (net gaps: the
cars' lengths are not in the data), so positions and gaps agree exactly whatever gap update drove them.
Steps past an event's length repeat its last state.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..params import EcoError
from ..physics.metrics import event_distance


def _x(v: torch.Tensor, dt: float) -> torch.Tensor:
    """Trapezoid positions [..., T] from speeds, 0 at t = 0."""
    x = torch.zeros_like(v)
    x[..., 1:] = torch.cumsum(0.5 * dt * (v[..., 1:] + v[..., :-1]), dim=-1)
    return x


def trajectory_arrays(trajs: dict[str, dict], es, dt: float, cars: dict | None = None) -> dict[str, np.ndarray]:
    """The arrays of ``trajectories.npz`` (see the module doc) of ``trajs`` ({row: the trajectory of its car})
    and ``cars`` ({row: its string's cars, ``evaluation.platoon.string_cars``}, or None: each car alone; a
    row without a string: its car alone)."""
    out = {
        "names": np.asarray(es.names, dtype=np.str_),
        "dt": np.float64(dt),
        "models": np.asarray(list(trajs), dtype=np.str_),
    }
    lead_v = es.td["v_lead"].double()
    lead_x = es.td["gap"].double()[:, :1] + _x(lead_v, dt)  # every row's first car starts at x = 0, as recorded
    for row, tr in trajs.items():
        cs = cars[row] if cars is not None and row in cars else [tr]
        v, a, g = (torch.stack([c[k].double() for c in cs], dim=1) for k in ("v", "accel", "gap"))
        x = lead_x[:, None] - g.cumsum(dim=1)  # each car at its car ahead's x minus its gap
        for k, arr in (("v", v), ("accel", a), ("gap", g), ("x", x)):
            out[f"{row}/{k}"] = arr.float().numpy()
        out[f"{row}/length"] = torch.stack([c["length"] for c in cs], dim=1).numpy().astype(np.int64)
    out["leader/v"] = lead_v.float().numpy()
    out["leader/x"] = lead_x.float().numpy()
    return out


def write_trajectories(path: str | Path, trajs: dict[str, dict], es, dt: float, cars: dict | None = None) -> Path:
    """Write ``trajectory_arrays`` to ``path`` (compressed .npz, no pickled objects)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **trajectory_arrays(trajs, es, dt, cars))
    return path


def row_distances(path: str | Path, row: str) -> dict[str, float]:
    """Event name -> the distance (m, the metrics' trapezoid of its speeds) the car of ``row`` drove in the
    ``trajectories.npz`` at ``path`` (the file, or the run dir holding it): the end positions an oracle at
    equal distance must reach (``oracle.end_target``)."""
    path = Path(path)
    f = path / "trajectories.npz" if path.is_dir() else path
    if not f.is_file():
        raise EcoError(
            f"{path}: no trajectories.npz there (an evaluation with save_trajectories=true writes one, "
            "e.g. python evaluate.py checkpoint=<run> save_trajectories=true)"
        )
    with np.load(f, allow_pickle=False) as z:
        rows = [str(m) for m in z["models"]]
        if row not in rows:
            raise EcoError(f"{f}: no row '{row}' (its rows: {', '.join(rows)}): set oracle.end_row")
        v = torch.from_numpy(z[f"{row}/v"][:, 0]).double()
        length = torch.from_numpy(z[f"{row}/length"][:, 0])
        dist = event_distance(v, length, float(z["dt"]))
        return dict(zip((str(n) for n in z["names"]), dist.tolist()))
