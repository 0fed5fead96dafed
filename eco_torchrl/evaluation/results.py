"""An evaluation's result: every model's Table-1 row against the humans on the same events (the
``metrics.json`` of train.py, evaluate.py, the oracle and the SUMO co-simulation), its markdown
``table.md`` with the paper's rows where the events are the paper's test events, and the files."""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..data import EventSet
from ..env.rollout import metrics_of
from ..physics.metrics import (
    STALL_MARGIN,
    STALL_MIN_S,
    STALL_SPEED,
    compare_to_reference,
    public,
)
from .fuel import markdown_fuel_tables
from .platoon import ORACLE, markdown_platoon

PAPER_TABLE1 = {  # Zhong et al., medians on the 403 test events
    "EcoFollower (paper)": {"ttc_median": 11.399, "jerk_median": 0.377, "headway_median": 1.393, "fuel_median": 0.86},
    "IDM (paper)": {"ttc_median": 14.788, "jerk_median": 1.187, "headway_median": 0.503, "fuel_median": 0.87},
    "ground truth (paper)": {"ttc_median": 4.625, "jerk_median": 0.676, "headway_median": 1.476, "fuel_median": 0.96},
}


def is_paper_reference(split: str, data: str, subset: str) -> bool:
    """Whether the evaluated events are the paper's 403 test events (``data.split=paper`` on the NGSIM
    data, the test subset): only then does table.md quote the paper's Table 1. The one home of this rule."""
    return split == "paper" and subset == "test" and data.startswith("ngsim")


def evaluate_trajectories(
    trajs: dict[str, dict],
    env_cfg,
    es: EventSet,
    data: str,
    split: str,
    paper_reference: bool = False,
    safety: bool | None = None,
) -> dict:
    """``trajs`` maps model name -> trajectories on ``es``; must include ``human``.
    ``paper_reference``: the events are the paper's 403 test events (table.md then quotes the
    paper's rows); ``safety``: whether the controlled models ran behind the safety filter."""
    models = {name: metrics_of(t, env_cfg) for name, t in trajs.items()}
    models = with_oracle_share({k: public(m) for k, m in compare_to_reference(models, "human").items()})
    out = {
        "data": data,
        "split": split,
        "n_events": len(es),
        "n_steps": es.n_steps,
        "models": models,
        "paper_reference": bool(paper_reference),
    }
    if safety is not None:
        out["safety"] = bool(safety)
    return out


def with_oracle_share(models: dict[str, dict]) -> dict[str, dict]:
    """With an ``oracle`` row: every row's fuel_saving_share_of_oracle = its fuel saving vs the
    humans divided by the oracle's (same events, same steps)."""
    if ORACLE not in models:
        return models
    ref = models[ORACLE]["fuel_saving_vs_human_pct"]
    return {
        k: {**m, "fuel_saving_share_of_oracle": m["fuel_saving_vs_human_pct"] / ref if ref else float("nan")}
        for k, m in models.items()
    }


COLUMNS = [
    ("ttc_median", "TTC med (s)", 3),
    ("headway_median", "headway med (s)", 3),
    ("headway_mean", "headway mean (s)", 3),
    ("jerk_median", "jerk med (m/s^3)", 3),
    ("jerk_mean", "jerk mean (m/s^3)", 3),
    ("fuel_median", "fuel med (mL/s)", 3),
    ("fuel_mean", "fuel mean (mL/s)", 3),
    ("fuel_per_km_ml", "fuel (mL/km)", 1),
    ("fuel_saving_vs_human_pct", "fuel saving vs human (%)", 2),
    ("fuel_per_km_saving_vs_human_pct", "fuel/km saving (%)", 2),
    ("distance_gap_vs_human_pct", "distance vs human (%)", 2),
    ("distance_gap_vs_leader_pct", "distance vs leader (%)", 2),
    ("stall_frac", "stall share (%)", 3),
    ("stalled_events", "stalled events", 0),
    ("fuel_saving_share_of_oracle", "share of oracle saving", 3),
    ("collisions", "collisions", 0),
    ("events_compared", "events compared", 0),
    ("shield_active_frac", "shield active (%)", 3),
    ("emergency_brake_steps", "emergency steps", 0),
]


def _fmt(x, nd):
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return f"{x:.{nd}f}" if nd else f"{int(x)}"


def markdown_table(result: dict) -> str:
    has_share = any("fuel_saving_share_of_oracle" in m for m in result["models"].values())
    cols = [c for c in COLUMNS if has_share or c[0] != "fuel_saving_share_of_oracle"]
    head = "| model | " + " | ".join(c[1] for c in cols) + " |"
    shield = {True: " Controlled models ran behind the safety filter.", False: " No safety filter."}
    lines = [
        f"Data: {result['data']}, split: {result['split']}, {result['n_events']} events, {result.get('n_steps', '?')} steps."
        + shield.get(result.get("safety"), ""),
        "",
        head,
        "|" + "---|" * (len(cols) + 1),
    ]
    crashed, stalled = [], []
    for name, m in result["models"].items():
        label = name
        if m.get("collisions", 0):
            label = f"{name} (COLLIDED)"
            crashed.append(name)
        if m.get("stalled_events", 0):
            label = f"{label} (STALLED)"
            stalled.append(name)
        row = {
            k: (100.0 * m[k] if k in ("shield_active_frac", "stall_frac") and k in m else m.get(k)) for k, _, _ in cols
        }
        lines.append(f"| {label} | " + " | ".join(_fmt(row[k], nd) for k, _, nd in cols) + " |")
    if result.get("paper_reference"):
        for name, m in PAPER_TABLE1.items():
            lines.append(f"| {name} | " + " | ".join(_fmt(m.get(k), nd) for k, _, nd in cols) + " |")
    if crashed:
        lines += [
            "",
            f"COLLIDED: {', '.join(crashed)} had collisions. Every saving compares only the events "
            "that the model and the human both completed ('events compared'); the raw fuel of the "
            "collided events is left out of the savings, never counted as one.",
        ]
    if stalled:
        lines += [
            "",
            f"STALLED: {', '.join(stalled)} stood still in a free lane for at least "
            f"{STALL_MIN_S:g} s in some events (below {STALL_SPEED:g} m/s while the leader moved and the gap "
            f"exceeded the safety rule's by {STALL_MARGIN:g} m): its fuel saving is partly not driving.",
        ]
    return "\n".join(lines) + "\n" + markdown_fuel_tables(result) + markdown_platoon(result)


def write_outputs(run_dir: str | Path, result: dict, extra_md: str = "") -> Path:
    """metrics.json and table.md (the rows, then ``extra_md``: e.g. the generalization table) in ``run_dir``."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "metrics.json").write_text(json.dumps(result, indent=2, allow_nan=True))
    (run_dir / "table.md").write_text(markdown_table(result) + (f"\n{extra_md}" if extra_md else ""))
    return run_dir / "metrics.json"
