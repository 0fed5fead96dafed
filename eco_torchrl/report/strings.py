"""The string's saving against the share of controlled cars (``python -m eco_torchrl.report strings
<dirs>``): every evaluation with a ``platoon`` block under the given dirs (e.g. the jobs of
``sweeps/penetration.yaml``), one row per run and model, and the plot of the string's saving against
penetration (controlled cars / cars) per model."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

COLUMNS = (
    "pattern",
    "cars",
    "controlled",
    "penetration",
    "model",
    "string_saving_pct",
    "humans_saving_pct",
    "own_saving_pct",
    "last_car_distance_pct",
    "speed_amplification_last",
    "collisions_behind",
    "run",
)


def collect_strings(dirs: list[Path]) -> list[dict]:
    """One row per (run, model row with a platoon block) of every metrics.json under ``dirs``."""
    rows = []
    for d in dirs:
        for m in sorted(Path(d).rglob("metrics.json")):
            r = json.loads(m.read_text())
            for model, row in r.get("models", {}).items():
                b = row.get("platoon")
                if b is None or model == "human":
                    continue
                s = b["string"]["vt_micro"]
                rows.append(
                    {
                        "pattern": b["pattern"],
                        "cars": b["cars"],
                        "controlled": b["controlled"],
                        "penetration": b["controlled"] / b["cars"],
                        "model": model,
                        "string_saving_pct": s["saving_vs_baseline_pct"],
                        "humans_saving_pct": s["humans_saving_vs_baseline_pct"],
                        "own_saving_pct": s["own_saving_vs_baseline_pct"],
                        "last_car_distance_pct": b["last_car_distance_vs_baseline_pct"],
                        "speed_amplification_last": b["speed_amplification_last"],
                        "collisions_behind": b["collisions_behind"],
                        "run": str(m.parent),
                    }
                )
    return sorted(rows, key=lambda x: (x["model"], x["penetration"]))


def _f(x, nd):
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def render_strings(rows: list[dict]) -> str:
    lines = [
        "String saving against penetration (VT-Micro; savings against the string behind the recorded "
        "human, whose controlled positions the human drivers' model takes):",
        "",
        "| model | pattern | penetration | string saving | human drivers' saving | first controlled car's own "
        "saving | last car's distance vs baseline | speed ampl. last | collisions behind |",
        "|" + "---|" * 9,
    ]
    for r in rows:
        lines.append(
            f"| {r['model']} | `{r['pattern']}` | {r['controlled']}/{r['cars']} | {_f(r['string_saving_pct'], 2)} % | "
            f"{_f(r['humans_saving_pct'], 2)} % | {_f(r['own_saving_pct'], 2)} % | "
            f"{_f(r['last_car_distance_pct'], 2)} % | {_f(r['speed_amplification_last'], 3)} | "
            f"{r['collisions_behind']} |"
        )
    return "\n".join(lines) + "\n"


def write_strings(rows: list[dict], out: Path) -> list[Path]:
    """``strings.md``, ``strings.csv`` and ``strings.png`` (the string's saving against penetration) in ``out``."""
    import matplotlib  # lazy: matplotlib and its Agg backend only when a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: (the same)

    out.mkdir(parents=True, exist_ok=True)
    (out / "strings.md").write_text(render_strings(rows))
    with open(out / "strings.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    fig, ax = plt.subplots(figsize=(6, 4))
    for model in dict.fromkeys(r["model"] for r in rows):
        pts = sorted((r["penetration"], r["string_saving_pct"]) for r in rows if r["model"] == model)
        ax.plot([0.0] + [p for p, _ in pts], [0.0] + [s for _, s in pts], marker="o", label=model)  # 0: the baseline
    ax.set_xlabel("controlled cars / cars in the string")
    ax.set_ylabel("string fuel saving vs its human baseline (%)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "strings.png", dpi=120)
    plt.close(fig)
    return [out / "strings.md", out / "strings.csv", out / "strings.png"]


def plot_time_space(npz: Path, out: Path, event: int | str = 0, models: list[str] | None = None) -> Path:
    """A time-space diagram of one event of ``trajectories.npz`` (``evaluate.py save_trajectories=true``):
    every car of each model row's string (the recorded leader dashed), coloured by speed, one panel per
    row (default: every row, the human-led baseline first)."""
    import matplotlib  # lazy: matplotlib and its Agg backend only when a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: (the same)

    with np.load(npz, allow_pickle=False) as z:
        names = list(z["names"])
        e = names.index(event) if isinstance(event, str) else int(event)
        rows = list(models or z["models"])
        dt = float(z["dt"])
        data = {r: (z[f"{r}/x"][e], z[f"{r}/v"][e], z[f"{r}/length"][e]) for r in rows}
        lead_x, lead_v = z["leader/x"][e], z["leader/v"][e]
    fig, axes = plt.subplots(1, len(rows), figsize=(4.5 * len(rows), 4), sharey=True, squeeze=False)
    vmax = max(float(lead_v.max()), max(float(v.max()) for _, v, _ in data.values()))
    for ax, r in zip(axes[0], rows):
        x, v, L = data[r]
        n = int(L.min())
        t = np.arange(n) * dt
        ax.plot(t, lead_x[:n], "k--", lw=1, label="leader (recorded)")
        for p in range(x.shape[0]):
            sc = ax.scatter(t, x[p, :n], c=v[p, :n], s=1, cmap="viridis", vmin=0, vmax=vmax)
        ax.set_title(f"{r} ({x.shape[0]} cars)")
        ax.set_xlabel("time (s)")
    axes[0][0].set_ylabel("position (m)")
    axes[0][0].legend(loc="upper left")
    fig.colorbar(sc, ax=axes[0].tolist(), label="speed (m/s)")
    fig.suptitle(f"event {names[e]}")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def plot_amplification(metrics: Path, out: Path) -> Path:
    """Each model row's speed amplification (std over the recorded leader's) at each position of its
    string, from an evaluation's metrics.json with a platoon block: string stability at a glance."""
    import matplotlib  # lazy: matplotlib and its Agg backend only when a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: (the same)

    r = json.loads(Path(metrics).read_text())
    fig, ax = plt.subplots(figsize=(6, 4))
    for model, row in r["models"].items():
        if "platoon" in row:
            pos = row["platoon"]["positions"]
            ax.plot([q["position"] for q in pos], [q["speed_amplification"] for q in pos], marker="o", label=model)
    ax.axhline(1.0, color="0.5", lw=0.8)
    ax.set_xlabel("position in the string (0: the first follower)")
    ax.set_ylabel("speed std / the leader's")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
