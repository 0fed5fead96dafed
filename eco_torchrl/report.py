"""Summarise runs: python -m eco_torchrl.report <dir> [<dir> ...] [--model ecofollower] [--out summary.md]

Finds every metrics.json under the given directories (single runs or Hydra multirun
sweeps), prints one row per run (with its command-line overrides) and the mean, std,
min and max over runs of each metric, and optionally writes the same as Markdown.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

KEYS = [
    ("fuel_saving_vs_human_pct", "fuel saving %"),
    ("fuel_per_km_saving_vs_human_pct", "fuel/km saving %"),
    ("distance_gap_vs_human_pct", "distance vs human %"),
    ("fuel_mean", "fuel mean mL/s"),
    ("fuel_median", "fuel med mL/s"),
    ("headway_median", "headway med s"),
    ("jerk_median", "jerk med m/s^3"),
    ("ttc_median", "TTC med s"),
    ("collisions", "collisions"),
]


def _overrides(run: Path) -> str:
    f = run / ".hydra" / "overrides.yaml"
    if not f.is_file():
        return ""
    lines = [ln.strip()[2:] for ln in f.read_text().splitlines() if ln.strip().startswith("- ")]
    return " ".join(ln for ln in lines if not ln.startswith("hydra."))


def collect(dirs: list[Path], model: str) -> list[dict]:
    rows = []
    for d in dirs:
        for f in sorted(Path(d).rglob("metrics.json")):
            m = json.loads(f.read_text())
            if model not in m.get("models", {}):
                continue
            rows.append({"run": str(f.parent), "overrides": _overrides(f.parent), "data": m["data"],
                         "n_events": m["n_events"], **m["models"][model]})
    return rows


def render(rows: list[dict], model: str) -> str:
    head = "| run | overrides | " + " | ".join(k[1] for k in KEYS) + " |"
    out = [f"{len(rows)} runs, model `{model}`", "", head, "|" + "---|" * (len(KEYS) + 2)]
    for r in rows:
        out.append(f"| {Path(r['run']).name} | {r['overrides']} | " + " | ".join(f"{r[k]:.3f}" for k, _ in KEYS) + " |")
    if len(rows) > 1:
        for name, fn in (("mean", statistics.mean), ("std", statistics.stdev), ("min", min), ("max", max)):
            out.append(f"| **{name}** | | " + " | ".join(f"{fn([r[k] for r in rows]):.3f}" for k, _ in KEYS) + " |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eco_torchrl.report", description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--model", default="ecofollower")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    missing = [d for d in a.dirs if not d.exists()]
    if missing:
        ap.error(f"not found: {', '.join(map(str, missing))}")
    rows = collect(a.dirs, a.model)
    if not rows:
        ap.error(f"no metrics.json with model '{a.model}' under {', '.join(map(str, a.dirs))}")
    text = render(rows, a.model)
    print(text)
    if a.out:
        a.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
