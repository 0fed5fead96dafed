"""Sweep results: python -m eco_torchrl.sweeps best <multirun dir> [--model ecofollower] [--out best.md]

``best``: the run of a sweep (e.g. an Optuna search, sweeps/optuna.yaml) with the highest validation
score (``metrics.json["training"]["best_val_score"]``, the objective train.py returns; validation
events only), and that run's test row. The test numbers are reported, never used to choose.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from ..report.runs import collect, render
from .common import fail, tool


def val_score(run: Path) -> float:
    s = json.loads((Path(run) / "metrics.json").read_text()).get("training", {}).get("best_val_score")
    return float(s) if s is not None else -math.inf


def best_run(sweep_dir: Path, model: str = "ecofollower") -> tuple[dict, float, int]:
    """(the report row of the best run by validation score, its score, the number of runs scored)."""
    rows = [(val_score(r["run"]), r) for r in collect([sweep_dir], model)]
    scored = [(s, r) for s, r in rows if math.isfinite(s)]
    if not scored:
        raise ValueError(
            f"no run under {sweep_dir} has a finite training.best_val_score "
            f"({len(rows)} metrics.json with model '{model}')"
        )
    s, r = max(scored, key=lambda t: t[0])
    return r, s, len(scored)


@tool
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eco_torchrl.sweeps", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("best", help="the best run of a sweep by validation score, and its test row")
    b.add_argument("dir", type=Path)
    b.add_argument("--model", default="ecofollower")
    b.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    if not a.dir.is_dir():
        fail(f"dir: {a.dir} is not a directory")
    try:
        row, score, n = best_run(a.dir, a.model)
    except ValueError as e:
        fail(f"dir: {e}")
    text = (
        f"best of {n} runs by validation score: {row['run']} (score {score:.4f}; {row['overrides']})\n"
        f"its test row:\n\n" + render([row], a.model)
    )
    print(text)
    if a.out:
        a.out.write_text(text)
    return 0
