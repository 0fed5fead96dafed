"""The paper's figures from trajectories: the data statistics and one event (Fig. 1), the indicator
distributions of every model (Fig. 2, 4, 5), the training curve (Fig. 3), the four indicators over one
event (Fig. 6), the generalization block (Fig. 7), and beyond the paper: Table 1 as a chart (Fig. 8),
VT-Micro's fuel map (Fig. 9), a time-space diagram of the string behind the car (Fig. 10) and one
scenario of each stress family (Fig. 11). The command is ``python -m eco_torchrl.report figures`` (``apps/figures.py``)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import torch

from ..params import EnvConfig
from ..physics import time_headway, ttc, vt_micro_fuel_rate
from ..physics.metrics import MOVING_SPEED, step_masks
from .training import plot_training_curve

# indicator -> (axis label with unit, histogram range clip as percentiles of the pooled samples);
# TTC spans decades: log-spaced bins on a log axis
INDICATORS = {
    "ttc": ("TTC while closing in (s)", (0.5, 99)),
    "jerk": ("|jerk| (m/s³)", (0, 99)),
    "headway": ("time headway (s)", (0, 99)),
    "fuel": ("fuel rate (mL/s)", (0, 99.5)),
}
FIGS = {"ttc": "fig2_ttc.png", "jerk": "fig4_jerk.png", "headway": "fig4_headway.png", "fuel": "fig5_fuel.png"}


def indicator_series(traj: dict, env_cfg) -> dict[str, torch.Tensor]:
    """[N, T] series of the four indicators, NaN where metrics.py leaves the step out (TTC and
    headway: moving states; TTC: closing in, finite; fuel: steps t < L-1; jerk: 1 <= t < L-1)."""
    v, gap, rel, a = (traj[k].double() for k in ("v", "gap", "rel", "accel"))
    state_m, step_m, jerk_m = step_masks(traj["length"], v.shape[1])
    moving = state_m & (v >= MOVING_SPEED)
    nan = torch.full_like(v, float("nan"))
    t = ttc(gap, rel)
    e = EnvConfig.merged(env_cfg)
    kw = {"a_min": e.fuel_a_min, "a_max": e.fuel_a_max}
    a_prev = torch.zeros_like(a)
    a_prev[:, 1:] = a[:, :-1]
    return {
        "ttc": torch.where(moving & torch.isfinite(t) & (t > 0), t, nan),
        "headway": torch.where(moving, time_headway(gap, v), nan),
        "jerk": torch.where(jerk_m, ((a - a_prev) / e.dt).abs(), nan),
        "fuel": torch.where(step_m, vt_micro_fuel_rate(v, a, **kw), nan),
    }


def _samples(x: torch.Tensor) -> np.ndarray:
    x = x.numpy().ravel()
    return x[np.isfinite(x)]


LOG_BINS = {"ttc"}


def shared_bins(samples: list[np.ndarray], clip: tuple[float, float], n: int = 60, log: bool = False) -> np.ndarray:
    """One set of bin edges for every model: over the pooled samples, clipped to the percentiles
    (``log``: log-spaced, for positive samples)."""
    pooled = np.concatenate([s for s in samples if s.size]) if any(s.size for s in samples) else np.zeros(1)
    lo, hi = np.percentile(pooled, clip)
    if not hi > lo:
        hi = lo + 1.0
    if log:
        lo = max(lo, 1e-3)
        return np.geomspace(lo, max(hi, 10 * lo), n + 1)
    return np.linspace(lo, hi, n + 1)


def _plt():
    import matplotlib  # lazy: matplotlib and its Agg backend only when a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib and its Agg backend only when a figure is drawn

    return plt


def _save(fig, path: Path) -> None:
    """Lay out, write (110 dpi) and close a figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)


def plot_distribution(series: dict[str, dict], key: str, path: Path) -> None:
    plt = _plt()
    label, clip = INDICATORS[key]
    samples = {m: _samples(s[key]) for m, s in series.items()}
    bins = shared_bins(list(samples.values()), clip, log=key in LOG_BINS)
    fig, ax = plt.subplots(figsize=(7, 4))
    for m, x in samples.items():
        med = np.median(x) if x.size else float("nan")
        ax.hist(
            np.clip(x, bins[0], bins[-1]),
            bins=bins,
            density=True,
            histtype="step",
            lw=1.5,
            label=f"{m} (median {med:.3f}, n={x.size})",
        )
    if key in LOG_BINS:
        ax.set_xscale("log")
    ax.set_xlabel(label + (", log scale" if key in LOG_BINS else ""))
    ax.set_ylabel("density (1/unit of x)")
    ax.set_title(f"{label}: same bins for every model; values beyond the range are in the edge bins", fontsize=9)
    ax.legend(fontsize=8)
    _save(fig, path)


def plot_data(es, event: int, path: Path, dt: float) -> None:
    """Fig. 1: distributions of speed, gap, relative speed and headway over the set; one event."""
    plt = _plt()
    td = es.td
    state_m, _, _ = step_masks(es.length, td["v"].shape[1])
    v, gap, rel = (td[k][state_m].numpy() for k in ("v", "gap", "rel"))
    mv = v >= MOVING_SPEED
    h = time_headway(torch.as_tensor(gap[mv]), torch.as_tensor(v[mv])).numpy()
    fig, axs = plt.subplots(2, 3, figsize=(13, 7))
    for ax, x, lab in zip(
        axs[0], (v, gap, rel), ("follower speed (m/s)", "gap (m)", "relative speed v_lead − v (m/s)")
    ):
        ax.hist(x, bins=60, color="C0")
        ax.set_xlabel(lab)
        ax.set_ylabel("states")
    axs[1, 0].hist(np.clip(h, 0, np.percentile(h, 99)) if h.size else h, bins=60, color="C0")
    axs[1, 0].set_xlabel(f"time headway (s), moving states (v ≥ {MOVING_SPEED} m/s)")
    axs[1, 0].set_ylabel("states")
    L = int(es.length[event])
    t = np.arange(L) * dt
    axs[1, 1].plot(t, td["v"][event, :L].numpy(), label="follower")
    axs[1, 1].plot(t, td["v_lead"][event, :L].numpy(), label="lead")
    axs[1, 1].set_xlabel("time (s)")
    axs[1, 1].set_ylabel("speed (m/s)")
    axs[1, 1].legend(fontsize=8)
    axs[1, 1].set_title(f"event {es.names[event]}", fontsize=9)
    axs[1, 2].plot(t, td["gap"][event, :L].numpy(), color="C2")
    axs[1, 2].set_xlabel("time (s)")
    axs[1, 2].set_ylabel("gap (m)")
    fig.suptitle(f"{len(es)} events, {es.n_steps} states ({es.source})", fontsize=10)
    _save(fig, path)


def plot_event(series: dict[str, dict], trajs: dict[str, dict], event: int, name: str, path: Path, dt: float) -> None:
    """Fig. 6: the four indicators over time on one event, every model."""
    plt = _plt()
    fig, axs = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    for m, s in series.items():
        L = int(trajs[m]["length"][event])
        t = np.arange(L) * dt
        for ax, key in zip(axs, ("ttc", "headway", "jerk", "fuel")):
            ax.plot(t, s[key][event, :L].numpy(), lw=1, label=m)
    for ax, key in zip(axs, ("ttc", "headway", "jerk", "fuel")):
        ax.set_ylabel(INDICATORS[key][0])
    axs[0].set_yscale("log")
    axs[0].legend(fontsize=8)
    axs[0].set_title(f"event {name} (gaps in TTC/headway: not closing in / standing)", fontsize=9)
    axs[-1].set_xlabel("time (s)")
    _save(fig, path)


def training_curve(run: Path, path: Path) -> bool:
    f = run / "episodes.csv"
    if not f.is_file():
        return False
    with open(f) as fh:
        rows = [
            (int(r["episode"]), int(r["frames"]), float(r["reward_per_step"]), int(r["length"]), int(r["collision"]))
            for r in csv.DictReader(fh)
        ]
    plot_training_curve(rows, path)
    return path.is_file()


def plot_generalization(block: dict, path: Path) -> None:
    """The generalization block (stress/generalization.py) as a figure: per set, each model's fuel per km
    relative to IDM's (the goal line at 1.02) and its emergency-brake share beside IDM's."""
    plt = _plt()
    rows = block["rows"]
    models = list(rows)
    sets = list(rows[block["baseline"]])
    x = np.arange(len(sets))
    w = 0.8 / len(models)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(max(7, 0.9 * len(sets) + 2), 7), sharex=True)
    for i, m in enumerate(models):
        ratio = [rows[m][s]["fuel_per_km_vs_idm"] or np.nan for s in sets]
        eb = [rows[m][s]["emergency_brake_frac"] or 0.0 for s in sets]
        a1.bar(x + (i - (len(models) - 1) / 2) * w, ratio, w, label=m)
        a2.bar(x + (i - (len(models) - 1) / 2) * w, eb, w, label=m)
    a1.axhline(1.02, color="k", ls="--", lw=1, label="goal: 1.02x IDM")
    lo = min(0.9, np.nanmin([rows[m][s]["fuel_per_km_vs_idm"] or 1 for m in models for s in sets]) - 0.02)
    a1.set_ylim(lo, None)
    a1.set_ylabel("fuel per km / IDM's")
    a2.set_ylabel("share of steps braked below a_min")
    a2.set_xticks(x)
    a2.set_xticklabels(sets, rotation=30, ha="right")
    a1.set_title(
        f"Generalization: {block['n_per_family']} scenarios per stress family (seed {block['seed']}), "
        f"safety {'on' if block['safety'] else 'off'}",
        fontsize=9,
    )
    a1.legend(fontsize=8)
    a2.legend(fontsize=8)
    _save(fig, path)


def plot_table1(result: dict, path: Path) -> None:
    """Table 1 as a chart: each model's fuel saving against the recorded humans (total fuel and per km) and
    its distance against the human's (a saving bought by lagging shows as a negative distance)."""
    plt = _plt()
    models = [m for m in result["models"] if m != "human"]
    rows = [result["models"][m] for m in models]
    x = np.arange(len(models))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(max(8, 1.6 * len(models) + 4), 3.8))
    a1.bar(x - 0.2, [r["fuel_saving_vs_human_pct"] for r in rows], 0.4, label="total fuel")
    a1.bar(x + 0.2, [r["fuel_per_km_saving_vs_human_pct"] for r in rows], 0.4, label="fuel per km")
    a1.set_ylabel("saving vs the recorded humans (%)")
    a1.legend(fontsize=8)
    a2.bar(x, [r["distance_gap_vs_human_pct"] for r in rows], 0.5, color="tab:gray")
    a2.axhline(0, color="k", lw=0.8)
    a2.set_ylabel("distance vs the human's (%)")
    for ax in (a1, a2):
        ax.set_xticks(x)
        ax.set_xticklabels(models, rotation=20, ha="right")
    fig.suptitle(f"{result['n_events']} events ({result['data'].split(':')[0]}, split {result['split']})", fontsize=9)
    _save(fig, path)


def plot_fuel_map(env_cfg, path: Path, trajs: dict | None = None) -> None:
    """VT-Micro's fuel rate (mL/s) over speed and acceleration, within its validity clip, with the
    speed-acceleration states each model visits (``trajs``: 2 % of their steps) over it."""
    plt = _plt()
    e = EnvConfig.merged(env_cfg)
    v = torch.linspace(0.0, 25.0, 126, dtype=torch.float64)
    a = torch.linspace(e.fuel_a_min, min(e.fuel_a_max, 2.5), 101, dtype=torch.float64)
    V, A = torch.meshgrid(v, a, indexing="xy")
    F = vt_micro_fuel_rate(V, A, e.fuel_a_min, e.fuel_a_max)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    cs = ax.contourf(V.numpy(), A.numpy(), F.numpy(), levels=20, cmap="viridis")
    fig.colorbar(cs, ax=ax, label="VT-Micro fuel rate (mL/s)")
    rng = np.random.default_rng(0)
    for m, t in (trajs or {}).items():
        vv, aa = t["v"][:, :-1].reshape(-1).numpy(), t["accel"][:, :-1].reshape(-1).numpy()
        keep = rng.random(vv.size) < 0.02
        ax.scatter(vv[keep], aa[keep], s=1.5, alpha=0.5, label=m)
    if trajs:
        ax.legend(fontsize=8, markerscale=6, loc="upper right")
    ax.set_xlabel("speed (m/s)")
    ax.set_ylabel("acceleration (m/s²)")
    ax.set_ylim(float(a[0]), float(a[-1]))
    _save(fig, path)


def plot_string(traj: dict, behind: dict, name: str, path: Path, dt: float) -> None:
    """A time-space diagram of one event: the recorded leader, the controlled car (``traj``: one event's v
    and gap) and the human drivers behind it (``behind``: ``physics.platoon.simulate_behind``'s v, gap
    [k, T]), each a position over time (the controlled car's start at 0)."""
    plt = _plt()
    L = int(traj["length"])
    t = np.arange(L) * dt
    x_car = np.concatenate([[0.0], np.cumsum(traj["v"][: L - 1].numpy() * dt)])
    x_lead = x_car + traj["gap"][:L].numpy()
    fig, ax = plt.subplots(figsize=(8, 5))
    ax.plot(t, x_lead, color="k", lw=1.6, label="leader (recorded)")
    ax.plot(t, x_car, color="tab:red", lw=1.6, label="controlled car")
    ahead = x_car
    for i in range(behind["v"].shape[0]):
        x_i = ahead - behind["gap"][i, :L].numpy()
        ax.plot(t, x_i, color="tab:blue", lw=0.9, alpha=0.8, label="human drivers behind" if i == 0 else None)
        ahead = x_i
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position (m)")
    ax.set_title(f"event {name}: the string behind the controlled car", fontsize=9)
    ax.legend(fontsize=8)
    _save(fig, path)


def plot_scenarios(sets: dict, path: Path, dt: float) -> None:
    """One scenario of each stress family: the leader's speed over time (``sets``: family -> EventSet)."""
    plt = _plt()
    n = len(sets)
    cols = 2
    fig, axs = plt.subplots((n + cols - 1) // cols, cols, figsize=(10, 1.9 * ((n + 1) // cols)), squeeze=False)
    for ax, (fam, es) in zip(axs.flat, sets.items()):
        L = int(es.length[0])
        t = np.arange(L) * dt
        ax.plot(t, es.td["v_lead"][0, :L].numpy(), color="k", lw=1)
        ax.set_title(fam, fontsize=9)
        ax.set_ylabel("leader (m/s)", fontsize=8)
    for ax in list(axs.flat)[n:]:
        ax.axis("off")
    for ax in axs[-1]:
        ax.set_xlabel("time (s)")
    _save(fig, path)
