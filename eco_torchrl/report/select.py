"""The rule that chooses a default (``python -m eco_torchrl.report select <dirs>``): a candidate is judged on
validation data only, under several energy models, with the traffic behind it and off I-80.

Its input is one validation evaluation per trained run (``evaluate.py split=val checkpoint=<run>
fuel_models=[vt_micro,hbefa4,fastsim:2012_Ford_Fusion] platoon.pattern='av human*5'``, the file
``sweeps/select.yaml`` runs it over a sweep's runs) and, through its ``checkpoint``, the run's own
validation stress rows at best.pt (``val_stress``: validation-seed scenarios of every stress family,
each driven by IDM too). Each run's score (``RULE``), in points of fuel saving:

- ``energy``: the smallest, over ``MODELS``, of the policy's saving vs the humans minus IDM's (the
  GA-calibrated IDM behind the same filter, on the same events);
- ``string``: the string's saving with five human drivers behind (VT-Micro, the whole string against
  the all-human string) minus IDM's string's;
- ``score = (energy + string) / 2 - 10 x (stress families failed) - 100 x (collisions + stalled events
  + lag)``: a family fails when its fuel per km is above IDM's or its emergency braking above
  max(1.5 x IDM's, 0.001) of its steps; ``lag`` counts a distance more than ``MAX_LAG_PCT`` % behind the
  humans'.

Settings are the runs' overrides without the seed; each gets the mean and 95 % t-interval over its
seeds, and ``--against`` a paired difference with the setting it names (paired by seed).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from .runs import _overrides, best_rows, ci95, run_config, seed_of, setting_of

MODELS = ("vt_micro", "hbefa4", "fastsim:2012_Ford_Fusion")  # the energy models the rule reads
MAX_LAG_PCT = 1.0  # % of the humans' distance (select_max_lag_pct's default)
FAMILY_PENALTY, HARD_PENALTY = 10.0, 100.0
EB_FLOOR, EB_RATIO = 0.001, 1.5  # emergency braking allowed: max(EB_RATIO x IDM's, EB_FLOOR) of the steps
RULE = (
    f"score = (energy + string) / 2 - {FAMILY_PENALTY:g} x failed stress families - {HARD_PENALTY:g} x "
    f"(collisions + stalled events + [distance < -{MAX_LAG_PCT:g} %]); energy = min over {', '.join(MODELS)} of "
    "(policy saving - IDM saving) on the validation events; string = (policy's string saving - IDM's) with five "
    f"humans behind; a family fails on fuel per km > IDM's or emergency braking > max({EB_RATIO:g} x IDM's, "
    f"{EB_FLOOR:g})"
)


class SelectError(ValueError):
    """A run that the rule cannot judge (what it lacks, and the command that adds it)."""


def _training(m: dict, run: Path) -> dict:
    """The trained run's training block: the evaluation's checkpoint dir's metrics.json."""
    ck = m.get("checkpoint")
    f = Path(str(ck)) / "metrics.json" if ck else None
    if f is None or not f.is_file():
        raise SelectError(
            f"{run}: its checkpoint {ck!r} is not a training run dir with metrics.json (the rule reads the "
            "run's own validation stress rows: evaluate a trained run, checkpoint=<its run dir>)"
        )
    return json.loads(f.read_text()).get("training") or {}


def stress_failures(training: dict) -> tuple[list[str], dict]:
    """Why best.pt's validation row fails its stress families (fuel per km above IDM's, emergency braking
    above the allowance: a family may fail on both), and that row's families."""
    at = best_rows(training)
    fams = (at[-1] if at else {}).get("stress_by_family") or {}
    failed = []
    for f, r in fams.items():
        ratio, eb, eb_idm = r.get("fuel_per_km_vs_idm"), r.get("emergency_brake_frac"), r.get("emergency_brake_idm")
        if ratio is not None and ratio > 1.0:
            failed.append(f"{f}: fuel per km {ratio:.3f} x IDM's")
        if eb is not None and eb_idm is not None and eb > max(EB_RATIO * eb_idm, EB_FLOOR):
            failed.append(f"{f}: emergency braking {eb:.4f} (IDM {eb_idm:.4f})")
    return failed, fams


def evaluated_split(run: Path) -> str | None:
    """The events an evaluation run drove (its config's ``split``: test, val, ...), None without its config."""
    return (run_config(run) or {}).get("split")


def judge(m: dict, training: dict, run: Path, row: str = "ecofollower") -> dict:
    """One run's components and score (``RULE``) from its validation evaluation ``m``."""
    split = evaluated_split(run)
    if split != "val":
        raise SelectError(f"{run}: it evaluated {split!r}: the rule reads validation evaluations (split=val) only")
    models = m.get("models", {})
    if row not in models or "idm" not in models:
        raise SelectError(f"{run}: no '{row}' and 'idm' rows (evaluate.py checkpoint=<run> policy=all)")
    p, b = models[row], models["idm"]
    lacking = [k for k in MODELS if k not in (p.get("fuel_models") or {})]
    if lacking:
        raise SelectError(f"{run}: no fuel model {', '.join(lacking)} (evaluate.py fuel_models=[{','.join(MODELS)}])")
    if "platoon" not in p:
        raise SelectError(f"{run}: no string behind the car (evaluate.py platoon.pattern='av human*5')")
    margins = {
        k: p["fuel_models"][k]["saving_vs_human_pct"] - b["fuel_models"][k]["saving_vs_human_pct"] for k in MODELS
    }
    string = (
        p["platoon"]["string"]["vt_micro"]["saving_vs_baseline_pct"]
        - b["platoon"]["string"]["vt_micro"]["saving_vs_baseline_pct"]
    )
    failed, fams = stress_failures(training)
    n_failed = len({f.split(":")[0] for f in failed})  # families, each counted once
    lag = p["distance_gap_vs_human_pct"] < -MAX_LAG_PCT
    hard = p["collisions"] + p.get("stalled_events", 0) + int(lag)
    energy = min(margins.values())
    return {
        "energy": energy,
        "string": string,
        "families": len(fams),
        "families_failed": n_failed,
        "failures": failed,
        "hard": hard,
        "score": 0.5 * (energy + string) - FAMILY_PENALTY * n_failed - HARD_PENALTY * hard,
        **{f"margin:{k}": v for k, v in margins.items()},
        "distance_pct": p["distance_gap_vs_human_pct"],
    }


def collect_judged(dirs: list[Path], row: str = "ecofollower") -> list[dict]:
    """Every validation evaluation under ``dirs`` judged: its run, setting, seed and ``judge``'s numbers."""
    out = []
    for f in sorted({f for d in dirs for f in Path(d).rglob("metrics.json")}):
        m = json.loads(f.read_text())
        if "training" in m:  # a training run itself (its test rows): judged through its validation evaluation
            continue
        ov = _overrides(f.parent).split()
        seed = seed_of(ov)
        keep = [o for o in ov if not o.startswith(("split=", "fuel_models=", "platoon.pattern=", "data="))]
        out.append(
            {
                "run": str(f.parent),
                "setting": setting_of(keep),
                "seed": seed,
                **judge(m, _training(m, f.parent), f.parent, row),
            }
        )
    return out


KEYS = ("score", "energy", "string", *(f"margin:{k}" for k in MODELS), "families_failed", "hard", "distance_pct")


def group_judged(rows: list[dict]) -> list[dict]:
    """Per setting: n, the seeds, and each of ``KEYS``' mean and 95 % half-width."""
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["setting"], []).append(r)
    out = []
    for s, rs in by.items():
        g = {"setting": s, "n": len(rs), "seeds": sorted(r["seed"] for r in rs if r["seed"] is not None), "rows": rs}
        for k in KEYS:
            g[k], g[f"{k}_ci"] = ci95([r[k] for r in rs])
        out.append(g)
    return sorted(out, key=lambda g: -g["score"])


def paired(a: dict, b: dict, key: str = "score") -> tuple[float, float, int]:
    """Mean and 95 % half-width of a's ``key`` minus b's over the seeds both have, and their number."""
    sa, sb = ({r["seed"]: r[key] for r in g["rows"]} for g in (a, b))
    common = sorted(set(sa) & set(sb) - {None})
    if not common:
        return math.nan, math.nan, 0
    m, h = ci95([sa[s] - sb[s] for s in common])
    return m, h, len(common)


def render_judged(groups: list[dict], against: str | None = None) -> str:
    base = next((g for g in groups if g["setting"] == against), None) if against else None
    head = (
        "| setting | n | score | energy (min margin over IDM) | "
        + " | ".join(f"margin {k}" for k in MODELS)
        + " | string margin | stress families failed | hard | distance (%) |"
        + (" paired vs base: score, energy, string |" if base else "")
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for g in groups:
        cells = [
            g["setting"] + (" **(base)**" if g is base else ""),
            str(g["n"]),
            f"{g['score']:.2f} +- {g['score_ci']:.2f}",
            f"{g['energy']:+.2f}",
            *(f"{g[f'margin:{k}']:+.2f}" for k in MODELS),
            f"{g['string']:+.2f}",
            f"{g['families_failed']:.1f}",
            f"{g['hard']:.1f}",
            f"{g['distance_pct']:+.2f}",
        ]
        if base:
            ds = [paired(g, base, k) for k in ("score", "energy", "string")]
            n = ds[0][2]
            cells.append(
                "-"
                if g is base or not n
                else "; ".join(f"{d:+.2f} [{d - h:+.2f}, {d + h:+.2f}]" for d, h, _ in ds) + f" (n={n})"
            )
        lines.append("| " + " | ".join(cells) + " |")
    return "## The selection rule (validation data only)\n\n" + RULE + ".\n\n" + "\n".join(lines) + "\n"
