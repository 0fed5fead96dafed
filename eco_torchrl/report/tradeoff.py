"""Trade-off plots across settings: fuel saving vs jerk, headway and TTC, error bars over seeds,
the Pareto front marked, the reference rows (human, IDM, oracle, MPC) as their own markers.

Which way is better: fuel saving larger; jerk smaller (comfort); headway and TTC larger (safer).
Headway "larger is safer" rather than "closer to the human's 1.476 s": the humans' median is a
description, not a target, and a larger headway only costs road capacity, which the distance
column already measures. The front is taken over the settings and the reference points together.
"""

from __future__ import annotations

from pathlib import Path

from .runs import group

AXES = {  # plot name -> (metric, axis label, smaller is better)
    "jerk": ("jerk_median", "median |jerk| (m/s³)", True),
    "headway": ("headway_median", "median time headway (s)", False),
    "ttc": ("ttc_median", "median |TTC| (s)", False),
}
Y = ("fuel_saving_vs_human_pct", "fuel saving vs human (%)")
MAX_LAG_PCT = 1.0  # a setting more than 1 % of distance behind the humans saves fuel by lagging (select_max_lag_pct)


def pareto_front(points: list[tuple[float, float]], x_smaller_better: bool) -> list[int]:
    """Indices of the non-dominated points (y larger is better; x as given), NaNs never on it."""

    def better_eq(a, b):
        xa, xb = (a[0], b[0]) if x_smaller_better else (-a[0], -b[0])
        return xa <= xb and a[1] >= b[1]

    ok = [i for i, p in enumerate(points) if p[0] == p[0] and p[1] == p[1]]
    return [i for i in ok if not any(j != i and better_eq(points[j], points[i]) and points[j] != points[i] for j in ok)]


def short_labels(settings: list[str]) -> list[str]:
    """Plot labels of settings: the overrides not shared by all of them, without the group prefix
    (``reward.w_fuel=2`` -> ``w_fuel=2``); ``defaults`` for a setting with none left."""
    tokens = [set(s.split()) for s in settings]
    common = set.intersection(*tokens) if tokens else set()

    def short(t: str) -> str:
        key, eq, value = t.partition("=")
        return key.split(".")[-1] + eq + value

    return [" ".join(sorted(short(t) for t in ts - common)) or "defaults" for ts in tokens]


def plot_tradeoffs(
    groups: list[dict], refs: dict[str, list[dict]], out_dir: Path
) -> tuple[list[Path], dict[str, list[str]]]:
    """Writes tradeoff_{jerk,headway,ttc}.png; returns the paths and, per plot, the points on the
    Pareto front (``S<i>`` for the i-th setting, else the reference row's name). A setting whose
    mean distance is more than ``MAX_LAG_PCT`` % behind the humans' is drawn as a red cross and
    kept off the front: its saving is partly lagging."""
    import matplotlib  # lazy: matplotlib and its Agg backend only when a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib and its Agg backend only when a figure is drawn

    ref_groups = {name: group([{"overrides": "", **m} for m in ms])[0] for name, ms in refs.items()}
    short = short_labels([g["setting"] for g in groups])
    paths, fronts = [], {}
    for name, (key, label, smaller) in AXES.items():
        fig, ax = plt.subplots(figsize=(7, 5))
        pts, labels = [], []
        lagging = []
        for i, g in enumerate(groups):
            x, y = g[f"{key}_mean"], g[f"{Y[0]}_mean"]
            lag = g.get("distance_gap_vs_human_pct_mean", 0.0) < -MAX_LAG_PCT
            ax.errorbar(
                x,
                y,
                xerr=g[f"{key}_std"],
                yerr=g[f"{Y[0]}_std"],
                fmt="x" if lag else "o",
                color="C3" if lag else "C0",
                capsize=3,
                label=f"more than {MAX_LAG_PCT:g} % behind the humans (not on the front)"
                if lag and not any(lagging)
                else None,
            )
            ax.annotate(
                f"S{i + 1} {short[i]} (n={g['n']})"
                + (f", {g['distance_gap_vs_human_pct_mean']:+.0f} % distance" if lag else ""),
                (x, y),
                textcoords="offset points",
                xytext=(4, 4),
                fontsize=7,
            )
            pts.append((x, y) if not lag else (float("nan"), float("nan")))  # never on the front
            labels.append(f"S{i + 1}")
            lagging.append(lag)
        for j, (rname, g) in enumerate(ref_groups.items()):
            x, y = g[f"{key}_mean"], g[f"{Y[0]}_mean"]
            ax.errorbar(
                x, y, xerr=g[f"{key}_std"], yerr=g[f"{Y[0]}_std"], fmt="s", color=f"C{j + 1}", capsize=3, label=rname
            )
            pts.append((x, y))
            labels.append(rname)
        front = sorted(pareto_front(pts, smaller), key=lambda i: pts[i][0])
        if front:
            ax.plot(
                [pts[i][0] for i in front],
                [pts[i][1] for i in front],
                "k--",
                lw=1,
                marker="o",
                ms=13,
                mfc="none",
                label="Pareto front",
                zorder=0,
            )
        fronts[name] = [labels[i] for i in front]
        ax.set_xlabel(label + (" (smaller is better)" if smaller else " (larger is safer)"))
        ax.set_ylabel(Y[1])
        ax.set_title(f"fuel saving vs {name}; S<i> = settings in summary.md order, n seeds, error bars: std over seeds")
        ax.title.set_fontsize(9)
        ax.legend(fontsize=8)
        fig.tight_layout()
        p = Path(out_dir) / f"tradeoff_{name}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths, fronts
