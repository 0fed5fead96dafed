"""Car-following events from raw NGSIM vehicle-trajectory CSV (public format, feet and ft/s).

An event is a run of consecutive frames in which a follower keeps the same
leader (``Preceding``) in the same lane, longer than ``min_duration`` seconds,
where every step passes the filters seen in the real data (follower speed >=
``v_min`` m/s, |relative speed| <= ``rel_max`` m/s, positive gap).  Gaps are
bumper to bumper: Local_Y(lead) - v_Length(lead) - Local_Y(follower)
(Local_Y is the front bumper).  Output columns: gap, v, rel, v_lead in m, m/s.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .events import DataError, EventSet, from_arrays

FT = 0.3048
REQUIRED = ("Vehicle_ID", "Frame_ID", "Local_Y", "v_Length", "v_Vel", "Lane_ID", "Preceding")


def extract_events(
    df: pd.DataFrame,
    min_duration: float = 15.0,
    v_min: float = 5.0,
    rel_max: float = 2.5,
    dt: float = 0.1,
    where: str = "dataframe",
) -> tuple[list[np.ndarray], list[str]]:
    missing = [c for c in REQUIRED if c not in df.columns]
    if missing:
        raise DataError(f"{where}: missing NGSIM columns {missing}")
    d = df[list(REQUIRED)].drop_duplicates(["Vehicle_ID", "Frame_ID"])
    lead = d.drop(columns=["Preceding"]).rename(
        columns={
            "Vehicle_ID": "Preceding",
            "Local_Y": "Y_lead",
            "v_Length": "len_lead",
            "v_Vel": "v_lead",
            "Lane_ID": "lane_lead",
        }
    )[["Preceding", "Frame_ID", "Y_lead", "len_lead", "v_lead", "lane_lead"]]
    m = d[d["Preceding"] > 0].merge(lead, on=["Preceding", "Frame_ID"], how="inner")
    m = m[m["Lane_ID"] == m["lane_lead"]].sort_values(["Vehicle_ID", "Frame_ID"])
    gap = (m["Y_lead"] - m["len_lead"] - m["Local_Y"]).to_numpy() * FT
    v = m["v_Vel"].to_numpy() * FT
    vl = m["v_lead"].to_numpy() * FT
    rel = vl - v
    keep = (v >= v_min) & (np.abs(rel) <= rel_max) & (gap > 0)
    m = m.assign(gap=gap, v=v, rel=rel, vl=vl)[keep]
    if m.empty:
        return [], []
    veh, pre, lane, fr = (m[c].to_numpy() for c in ("Vehicle_ID", "Preceding", "Lane_ID", "Frame_ID"))
    brk = np.ones(len(m), dtype=bool)
    brk[1:] = (veh[1:] != veh[:-1]) | (pre[1:] != pre[:-1]) | (lane[1:] != lane[:-1]) | (fr[1:] != fr[:-1] + 1)
    vals = m[["gap", "v", "rel", "vl"]].to_numpy()
    arrays, names = [], []
    min_steps = int(round(min_duration / dt))
    starts = np.flatnonzero(brk)
    ends = np.append(starts[1:], len(m))
    for s, e in zip(starts, ends):
        if e - s > min_steps:
            arrays.append(vals[s:e].copy())
            names.append(f"veh{veh[s]}_lead{pre[s]}_frame{fr[s]}")
    return arrays, names


def extract_csv(path: str | Path, **kw) -> EventSet:
    path = Path(path)
    try:
        df = pd.read_csv(path)
    except Exception as e:
        raise DataError(f"{path}: unreadable CSV ({type(e).__name__}: {e})") from None
    arrays, names = extract_events(df, where=str(path), **kw)
    if not arrays:
        raise DataError(f"{path}: no car-following event passes the filters")
    return from_arrays(arrays, names, f"ngsim-csv:{path}")
