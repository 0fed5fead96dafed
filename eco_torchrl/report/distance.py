"""The fuel-distance trade-off of every controller family, and each row's share of the ceiling at its own
distance (``python -m eco_torchrl.report distance <dirs>``).

A follower that ends behind the human travels less and burns less, so a saving and a share of the oracle's
saving mean little without the distance they were bought at. Every row of every ``metrics.json`` under the
dirs is a point (distance vs human %, fuel saving vs human %), grouped by family (the row: ``ecofollower``,
``mpc``, ``idm`` and ``idm:<name>``, ``oracle``, ...) and setting (the run's overrides, seeds averaged).
The oracle's points (oracle runs at several ``oracle.end_offset_pct``, or solved to a run's own end
positions with ``oracle.end_target``) make the ceiling as a function of distance: piecewise linear between
them, and a row's share of the ceiling is its saving over the ceiling's at the row's own distance (only
within the oracle points' range, widened by ``TOL_PCT``: no extrapolation).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from ..params import override_key
from .runs import _overrides, setting_of

TOL_PCT = 0.05  # points of distance within which an oracle point counts as at a row's distance
# overrides that say where a point was evaluated, not which controller it is
NOT_A_CONTROLLER = ("data", "oracle", "checkpoint", "save_trajectories", "every", "split", "fuel_models")
FAMILIES = {"ecofollower": "RL", "mpc": "eco MPC", "mpc_eco": "eco MPC", "idm": "IDM", "oracle": "oracle"}


def family_of(row: str) -> str:
    return FAMILIES.get(row.split(":")[0], row)


def _controller_setting(run: Path, row: str, m: dict) -> str:
    """A point's setting: an oracle run's end positions, else the run's (or its trained run's) overrides."""
    if row == "oracle" and "oracle" in m and "end_target" in m["oracle"]:
        e = m["oracle"]["end_target"]
        s = "the humans' end" if e["row"] == "human" else f"{e['row']}'s end"
        return (
            s
            + (f" {e['offset_pct']:+g} %" if e["offset_pct"] else "")
            + (f" -{e['margin_m']:g} m" if e["margin_m"] else "")
        )
    # (an evaluation of a trained run: the trained run's overrides, ``runs._overrides``)
    return setting_of([o for o in _overrides(run).split() if override_key(o).split(".")[0] not in NOT_A_CONTROLLER])


def distance_points(dirs: list[Path]) -> list[dict]:
    """Every row of every metrics.json under ``dirs``: family, row, setting, run, distance and savings.
    A point met twice (an oracle row is in its own run and in every evaluation with ``oracle=``) is kept
    once, the oracle run's label first."""
    files = sorted({f for d in dirs for f in Path(d).rglob("metrics.json")})
    pts, seen = [], {}
    for f in files:
        m = json.loads(f.read_text())
        for row, r in m.get("models", {}).items():
            if "fuel_saving_vs_human_pct" not in r or "distance_gap_vs_human_pct" not in r:
                continue
            p = {
                "family": family_of(row),
                "row": row,
                "setting": _controller_setting(f.parent, row, m),
                "run": str(f.parent),
                "data": m.get("data"),
                "n_events": m.get("n_events"),
                "distance_pct": float(r["distance_gap_vs_human_pct"]),
                "saving_pct": float(r["fuel_saving_vs_human_pct"]),
                "per_km_pct": float(r.get("fuel_per_km_saving_vs_human_pct", math.nan)),
                "collisions": int(r.get("collisions", 0)),
            }
            key = (row, round(p["distance_pct"], 6), round(p["saving_pct"], 6), p["n_events"])
            if key in seen:
                if row == "oracle" and "oracle" in m:  # the oracle run's own label
                    seen[key].update(setting=p["setting"], run=p["run"])
                continue
            seen[key] = p
            pts.append(p)
    return pts


def group_points(pts: list[dict]) -> list[dict]:
    """The points of one (family, row, setting) averaged (its seeds), with n and the spread of the saving."""
    out: dict[tuple, dict] = {}
    for p in pts:
        if p["row"] == "human":  # the origin of both axes
            continue
        g = out.setdefault((events(p), p["family"], p["row"], p["setting"]), {**p, "members": []})
        g["members"].append(p)
    for g in out.values():
        ms = g.pop("members")
        for k in ("distance_pct", "saving_pct", "per_km_pct"):
            g[k] = float(np.mean([x[k] for x in ms]))
        g["saving_std"] = float(np.std([x["saving_pct"] for x in ms], ddof=1)) if len(ms) > 1 else 0.0
        g["n"], g["collisions"] = len(ms), sum(x["collisions"] for x in ms)
        g["run"] = ms[0]["run"] if len(ms) == 1 else f"{len(ms)} runs"
    return sorted(out.values(), key=lambda g: (events(g), g["family"], g["row"], g["distance_pct"]))


def events(p: dict) -> str:
    """The events a point was measured on (its data and their number): points of other events never mix."""
    return f"{p['data']}, {p['n_events']} events"


def ceiling(groups: list[dict], on: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The oracle's (distance %, saving %) points on the events ``on`` (``events``; None: all) sorted by
    distance (one per distance)."""
    o = sorted(
        {(g["distance_pct"], g["saving_pct"]) for g in groups if g["family"] == "oracle" and on in (None, events(g))}
    )
    return np.array([d for d, _ in o]), np.array([s for _, s in o])


def ceiling_at(curve: tuple[np.ndarray, np.ndarray], distance_pct: float) -> float:
    """The oracle's saving at ``distance_pct``, linear between its points; NaN outside their range
    (widened by ``TOL_PCT``)."""
    d, s = curve
    if not len(d) or distance_pct < d[0] - TOL_PCT or distance_pct > d[-1] + TOL_PCT:
        return math.nan
    return float(np.interp(distance_pct, d, s))


def with_shares(groups: list[dict]) -> list[dict]:
    """Each group's ``ceiling_pct`` (the oracle's saving at its distance, on its events) and ``share``."""
    for g in groups:
        c = ceiling_at(ceiling(groups, events(g)), g["distance_pct"])
        g["ceiling_pct"] = c
        g["share"] = g["saving_pct"] / c if c == c and c > 0 else math.nan
    return groups


def _f(x: float, nd: int, sign: bool = False) -> str:
    return "-" if x != x else (f"{x:+.{nd}f}" if sign else f"{x:.{nd}f}")


def render_distance(groups: list[dict], mark: str | None = None) -> str:
    head = (
        "| events | family | setting | n | distance vs human (%) | fuel saving (%) | per km (%) | oracle at this distance (%) | "
        "share of it | collisions |\n|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for g in groups:
        star = " **(default)**" if mark is not None and g["setting"] == mark and g["family"] == "RL" else ""
        lines.append(
            f"| {events(g)} | {g['family']} ({g['row']}) | {g['setting']}{star} | {g['n']} | {_f(g['distance_pct'], 2, True)} | "
            f"{_f(g['saving_pct'], 2)} | {_f(g['per_km_pct'], 2)} | {_f(g['ceiling_pct'], 2)} | {_f(g['share'], 3)} | "
            f"{g['collisions']} |"
        )
    note = "\nThe humans are the origin of both axes. "
    for on in sorted({events(g) for g in groups}):
        d, _ = ceiling(groups, on)
        note += (
            f"The ceiling on {on}: {len(d)} oracle point(s), distance {d.min():+.2f} to {d.max():+.2f} % (a share "
            f"is given within that range +- {TOL_PCT} points only). "
            if len(d)
            else f"On {on} no oracle point: no share (python -m eco_torchrl.oracle oracle.end_offset_pct=...). "
        )
    note += "\n"
    return "## Fuel against distance\n\n" + head + "\n".join(lines) + "\n" + note


def plot_distance(groups: list[dict], path: Path, mark: str | None = None) -> Path:
    """Fuel saving against distance on one set of events (the one with an oracle and the most points), one
    colour per family (its settings joined by distance), the oracle's ceiling as a line, the default ringed."""
    import matplotlib  # lazy: matplotlib and its Agg backend only when a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib and its Agg backend only when a figure is drawn

    sets = {events(g) for g in groups}
    on = max(sets, key=lambda e: (len(ceiling(groups, e)[0]) > 0, sum(events(g) == e for g in groups), e))
    groups = [g for g in groups if events(g) == on]
    fig, ax = plt.subplots(figsize=(7.5, 5))
    fams = sorted({g["family"] for g in groups}, key=lambda f: (f == "oracle", f))
    for i, fam in enumerate(fams):
        gs = sorted((g for g in groups if g["family"] == fam), key=lambda g: g["distance_pct"])
        x, y = [g["distance_pct"] for g in gs], [g["saving_pct"] for g in gs]
        style = dict(color="k", marker="s", ls="-") if fam == "oracle" else dict(color=f"C{i}", marker="o", ls=":")
        ax.errorbar(x, y, yerr=[g["saving_std"] for g in gs], capsize=3, label=fam, **style)
        for g in gs:
            if mark is not None and fam == "RL" and g["setting"] == mark:
                ax.scatter([g["distance_pct"]], [g["saving_pct"]], s=220, facecolors="none", edgecolors="C3", zorder=5)
                ax.annotate(
                    "default", (g["distance_pct"], g["saving_pct"]), xytext=(6, -12), textcoords="offset points"
                )
    ax.axvline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel("distance vs human (%)  (right: further)")
    ax.set_ylabel("fuel saving vs human (%)")
    ax.set_title(f"fuel against distance ({on})", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


CSV_KEYS = (
    "family",
    "row",
    "setting",
    "n",
    "distance_pct",
    "saving_pct",
    "saving_std",
    "per_km_pct",
    "ceiling_pct",
    "share",
    "collisions",
    "run",
)


def write_rows(path: Path, groups: list[dict]) -> Path:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_KEYS, extrasaction="ignore")
        w.writeheader()
        w.writerows(groups)
    return path
