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
NOT_A_CONTROLLER = ("data", "oracle", "save_trajectories", "every", "split", "fuel_models", "policy")
# what a reference row (IDM, an MPC) depends on among a run's overrides (a checkpoint or a reward does not move it)
REFERENCE_KEYS = ("idm", "idm_extra", "mpc", "env", "safety")
FAMILIES = {"ecofollower": "RL", "mpc": "eco MPC", "mpc_eco": "eco MPC", "idm": "IDM", "oracle": "oracle"}


def family_of(row: str) -> str:
    return FAMILIES.get(row.split(":")[0], row)


def _setting(run: Path, family: str = "RL") -> str:
    """A run's setting of one row's controller: its overrides (an evaluation of a trained run: the trained
    run's, ``runs._overrides``) without those that only say where it was evaluated; for a reference row
    (IDM, an MPC) only those that move it (``REFERENCE_KEYS``)."""
    keys = [(o, override_key(o).split(".")[0]) for o in _overrides(run).split()]
    if family == "RL":
        return setting_of([o for o, k in keys if k not in NOT_A_CONTROLLER])
    return setting_of([o for o, k in keys if k in REFERENCE_KEYS])


def _target(m: dict) -> tuple[str, str] | None:
    """An oracle run solved to another evaluation's end positions: (that run dir, resolved; its row)."""
    e = (m.get("oracle") or {}).get("end_target") or {}
    if not e.get("run"):
        return None
    t = Path(e["run"])
    return str((t.parent if t.suffix == ".npz" else t).resolve()), e["row"]


def _oracle_setting(m: dict) -> str:
    e = m["oracle"]["end_target"]
    t = _target(m)
    s = "the humans' end" if t is None else f"{e['row']}'s own end ({_setting(Path(t[0]), family_of(e['row']))})"
    return (
        s
        + (f" {e['offset_pct']:+g} %" if e["offset_pct"] else "")
        + (f" -{e['margin_m']:g} m" if e["margin_m"] else "")
    )


def distance_points(dirs: list[Path]) -> list[dict]:
    """Every row of every metrics.json under ``dirs``: family, row, setting, runs, distance and savings, and for
    an oracle run solved to another run's end positions its ``target`` (run, row). A point met twice (an oracle
    row is in its own run and in every evaluation with ``oracle=``; a trained run's test row in its evaluation)
    is kept once, with every run it was met in (``runs``) and the oracle run's own label."""
    files = sorted({f for d in dirs for f in Path(d).rglob("metrics.json")})
    pts, seen = [], {}
    for f in files:
        m = json.loads(f.read_text())
        own_oracle = "end_target" in (m.get("oracle") or {})
        for row, r in m.get("models", {}).items():
            if "fuel_saving_vs_human_pct" not in r or "distance_gap_vs_human_pct" not in r:
                continue
            p = {
                "family": family_of(row),
                "row": row,
                "setting": _oracle_setting(m) if row == "oracle" and own_oracle else _setting(f.parent, family_of(row)),
                "run": str(f.parent),
                "runs": {str(f.parent.resolve())},
                "target": _target(m) if row == "oracle" and own_oracle else None,
                "data": m.get("data"),
                "n_events": m.get("n_events"),
                "distance_pct": float(r["distance_gap_vs_human_pct"]),
                "saving_pct": float(r["fuel_saving_vs_human_pct"]),
                "per_km_pct": float(r.get("fuel_per_km_saving_vs_human_pct", math.nan)),
                "collisions": int(r.get("collisions", 0)),
            }
            key = (row, round(p["distance_pct"], 6), round(p["saving_pct"], 6), p["n_events"])
            if key in seen:
                q = seen[key]
                q["runs"] |= p["runs"]
                if row == "oracle" and own_oracle:  # the oracle run's own label and target
                    q.update(setting=p["setting"], run=p["run"], target=p["target"])
                continue
            seen[key] = p
            pts.append(p)
    _exact_ceilings(pts)
    return pts


def _exact_ceilings(pts: list[dict]) -> None:
    """Each point with an oracle solved to its own end positions gets that oracle's saving (``exact_pct``)."""
    exact = {(*p["target"], events(p)): p["saving_pct"] for p in pts if p["target"]}  # (run, row, events)
    for p in pts:
        if p["family"] != "oracle":
            hits = [exact[k] for k in ((r, p["row"], events(p)) for r in p["runs"]) if k in exact]
            p["exact_pct"] = hits[0] if hits else math.nan


def group_points(pts: list[dict]) -> list[dict]:
    """The points of one (events, family, row, setting) averaged (its seeds), with n and the spread of the
    saving; an oracle solved to each member's own end positions gives the group its exact ceiling."""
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
        ex = [x.get("exact_pct", math.nan) for x in ms]
        g["exact"] = bool(ms) and all(e == e for e in ex)
        if g["exact"]:  # every member's share of its own ceiling, averaged
            g["ceiling_pct"] = float(np.mean(ex))
            g["share"] = float(np.mean([x["saving_pct"] / e for x, e in zip(ms, ex)]))
    return sorted(out.values(), key=lambda g: (events(g), g["family"], g["row"], g["distance_pct"]))


def events(p: dict) -> str:
    """The events a point was measured on (its data and their number): points of other events never mix."""
    return f"{p['data']}, {p['n_events']} events"


def shown(on: str) -> str:
    """``events`` as printed: a data dir by its last part, never a machine's path (``ngsim:/x/y/ngsim`` ->
    ``ngsim:ngsim``)."""
    data, _, rest = on.partition(", ")
    source, sep, where = data.partition(":")
    return f"{source}{sep}{Path(where).name if where else ''}, {rest}" if sep else on


def ceiling(groups: list[dict], on: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The ceiling as a curve: the points of the oracles at the humans' end positions moved by
    ``end_offset_pct`` (not those solved to one run's own end positions) on the events ``on`` (``events``;
    None: all), sorted by distance (one per distance)."""
    o = sorted(
        {
            (g["distance_pct"], g["saving_pct"])
            for g in groups
            if g["family"] == "oracle" and not g["target"] and on in (None, events(g))
        }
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
    """Each group's ``ceiling_pct`` and ``share``: exact where an oracle was solved to its own end positions
    (``ceiling`` = "exact"), else the curve's at its distance ("curve")."""
    for g in groups:
        if g["family"] == "oracle":  # (a ceiling itself)
            g["ceiling_pct"], g["share"], g["ceiling_kind"] = g["saving_pct"], math.nan, "-"
            continue
        if g.get("exact"):
            g["ceiling_kind"] = "exact"
            continue
        c = ceiling_at(ceiling(groups, events(g)), g["distance_pct"])
        g["ceiling_pct"], g["ceiling_kind"] = c, "curve" if c == c else "-"
        g["share"] = g["saving_pct"] / c if c == c and c > 0 else math.nan
    return groups


def _f(x: float, nd: int, sign: bool = False) -> str:
    return "-" if x != x else (f"{x:+.{nd}f}" if sign else f"{x:.{nd}f}")


def _ceiling(g: dict) -> str:
    if g["family"] == "oracle":
        return _f(g["saving_pct"], 2)
    return _f(g["ceiling_pct"], 2) + (" *" if g.get("ceiling_kind") == "exact" else "")


def render_distance(groups: list[dict], mark: str | None = None) -> str:
    head = (
        "| events | family | setting | n | distance vs human (%) | fuel saving (%) | per km (%) | oracle at this distance (%) | "
        "share of it | collisions |\n|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for g in groups:
        star = " **(default)**" if mark is not None and g["setting"] == mark and g["family"] == "RL" else ""
        lines.append(
            f"| {shown(events(g))} | {g['family']} ({g['row']}) | {g['setting']}{star} | {g['n']} | {_f(g['distance_pct'], 2, True)} | "
            f"{_f(g['saving_pct'], 2)} | {_f(g['per_km_pct'], 2)} | {_ceiling(g)} | {_f(g['share'], 3)} | "
            f"{g['collisions']} |"
        )
    note = (
        "\nThe humans are the origin of both axes. The oracle's saving at a row's distance is exact (marked *) where an "
        "oracle was solved to each of its runs' own end positions (oracle.end_target; the share is then the mean of "
        "the runs' shares), else read off the curve of the oracles at the humans' end positions moved by "
        "oracle.end_offset_pct, linear between them. "
    )
    for on in sorted({events(g) for g in groups}):
        d, _ = ceiling(groups, on)
        note += (
            f"The ceiling on {shown(on)}: {len(d)} oracle point(s), distance {d.min():+.2f} to {d.max():+.2f} % (a share "
            f"is given within that range +- {TOL_PCT} points only). "
            if len(d)
            else f"On {shown(on)} no oracle point: no share (python -m eco_torchrl.oracle oracle.end_offset_pct=...). "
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
        if fam == "oracle":  # the curve (the humans' end moved), and the oracles at runs' own end positions
            curve = [g for g in gs if not g["target"]]
            own = [g for g in gs if g["target"]]
            ax.plot([g["distance_pct"] for g in curve], [g["saving_pct"] for g in curve], "ks-", label="oracle")
            if own:
                ax.errorbar(
                    [g["distance_pct"] for g in own],
                    [g["saving_pct"] for g in own],
                    yerr=[g["saving_std"] for g in own],
                    fmt="k*",
                    ms=10,
                    capsize=3,
                    label="oracle at a setting's own end positions",
                )
            continue
        x, y = [g["distance_pct"] for g in gs], [g["saving_pct"] for g in gs]
        ax.errorbar(x, y, yerr=[g["saving_std"] for g in gs], capsize=3, label=fam, color=f"C{i}", marker="o", ls=":")
        for g in gs:
            if mark is not None and fam == "RL" and g["setting"] == mark:
                ax.scatter([g["distance_pct"]], [g["saving_pct"]], s=220, facecolors="none", edgecolors="C3", zorder=5)
                ax.annotate(
                    "default", (g["distance_pct"], g["saving_pct"]), xytext=(6, -12), textcoords="offset points"
                )
    ax.axvline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel("distance vs human (%)  (right: further)")
    ax.set_ylabel("fuel saving vs human (%)")
    ax.set_title(f"fuel against distance ({shown(on)})", fontsize=10)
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
    "ceiling_kind",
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
