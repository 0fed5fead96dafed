"""SUMO's emission models on (speed, acceleration) steps, through SUMO's own ``emissionsDrivingCycle``.

``fuel_rates(v, a, emission_class)`` writes the steps as one SUMO timeline (``time;speed;accel``,
m/s and m/s^2, no slope) and returns SUMO's fuel rate of every row in **mg/s**.  Facts this relies
on (SUMO 1.28, checked in tests/test_fuel_models.py):

- The acceleration column is given, so ``--compute-a`` (which assumes 1 s rows) is not used, and
  every row is computed on its own: the rows of many events can go into one file, in any order.
- SUMO's rates are per row; the sums it prints count each row as 1 s.  Callers integrate
  rate x dt themselves (``eco_torchrl.evaluation.fuel``).
- PHEMlight / PHEMlight5 classes need ``--phemlight-path`` ending in ``/`` (SUMO's own data dir).
- HBEFA and PHEMlight give zero fuel while coasting (a below the engine-drag deceleration).
"""

from __future__ import annotations

import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from . import SumoError, have_sumo, sumo_home, sumo_tool


def driving_cycle_binary() -> Path:
    if not have_sumo():
        raise SumoError("SUMO is not installed: pip install -e '.[sumo]' (or set SUMO_HOME)")
    return sumo_tool("emissionsDrivingCycle")


def fuel_rates(v, a, emission_class: str, workdir: str | Path | None = None) -> np.ndarray:
    """SUMO's fuel rate (mg/s) at each (v, a) row (1-D arrays of equal length), for the SUMO emission
    class ``emission_class`` (e.g. ``HBEFA4/PC_petrol_Euro-4``, ``PHEMlight5/PC_EU4_G``)."""
    return fuel_rates_many(v, a, [emission_class], workdir)[emission_class]


def fuel_rates_many(v, a, classes, workdir: str | Path | None = None, progress: bool = False) -> dict[str, np.ndarray]:
    """``fuel_rates`` for several classes: one timeline file, one emissionsDrivingCycle run per class."""
    v = np.asarray(v, dtype=np.float64).ravel()
    a = np.asarray(a, dtype=np.float64).ravel()
    if v.shape != a.shape:
        raise ValueError(f"v and a differ in length ({v.size} vs {a.size})")
    if v.size == 0:
        return {c: np.zeros(0) for c in classes}
    binary = driving_cycle_binary()
    out_rates = {}
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        tl = Path(tmp) / "timeline.csv"
        # time = row index: with the acceleration given, SUMO reads it only to label the output rows
        with open(tl, "w") as f:
            f.write("".join(f"{i};{x!r};{y!r}\n" for i, x, y in zip(range(v.size), v.tolist(), a.tolist())))
        if progress:
            print(f"[eco_torchrl] SUMO emissionsDrivingCycle -e {', '.join(classes)}: {v.size:,} steps", flush=True)
        # the classes run side by side (one process each), then are read in order
        procs = {c: _start(binary, tl, Path(tmp) / f"out{i}.csv", c) for i, c in enumerate(classes)}
        try:
            for i, (c, p) in enumerate(procs.items()):
                out_rates[c] = _collect(p, Path(tmp) / f"out{i}.csv", c, v.size)
        finally:  # a failed class (or Ctrl-C) leaves no SUMO process behind
            for p in procs.values():
                if p.poll() is None:
                    p.kill()
                    p.wait()
    return out_rates


def _start(binary: Path, tl: Path, out: Path, emission_class: str) -> subprocess.Popen:
    family = emission_class.split("/", 1)[0]
    cmd = [str(binary), "-t", str(tl), "-e", emission_class, "-o", str(out), "--precision", "6", "-W"]
    if family in ("PHEMlight", "PHEMlight5"):
        cmd += ["--phemlight-path", str(sumo_home() / "data" / "emissions" / family) + "/"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())


def _collect(p: subprocess.Popen, out: Path, emission_class: str, n: int) -> np.ndarray:
    stdout, stderr = p.communicate()
    if p.returncode != 0 or not out.is_file():
        msg = (stderr or stdout).strip().splitlines()
        raise SumoError(f"emissionsDrivingCycle -e {emission_class} failed: {msg[-1] if msg else p.returncode}")
    # columns: time;speed;accel;slope;CO;CO2;HC;PM;NOx;fuel;electricity (mg/s, fuel as mass)
    res = pd.read_csv(out, sep=";", header=None).to_numpy(dtype=np.float64)
    if res.shape != (n, 11):
        raise SumoError(f"emissionsDrivingCycle -e {emission_class}: expected {n} rows of 11 columns, got {res.shape}")
    return res[:, 9]


def _env() -> dict:
    return dict(os.environ, SUMO_HOME=str(sumo_home()))
