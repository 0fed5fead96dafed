"""One knob's curve: every setting's test numbers against the value of one config key, e.g. the
value-of-information curve (``env.preview_s``: the seconds of the leader's future the policy is told;
``mpc.preview_s`` for the MPC's evaluations).

A setting's x is the key's value in its runs' resolved config (``.hydra/config.yaml``), the value the
policy actually uses: a preview key (``env.preview_s``, ``env.preview_points``) of a run whose ``env.obs``
has no ``lead_preview`` is 0, as the observation's spec (``physics.observation.ObsSpec``) has it, so the
default runs are the curve's H = 0 point. The runs of one setting must agree on x.
"""

from __future__ import annotations

import math
from pathlib import Path

from .runs import ci95, run_config

ENV_PREVIEW_KEYS = ("env.preview_s", "env.preview_points")  # used only with env.obs's lead_preview


class CurveError(ValueError):
    """A run without the key, or one setting's runs at different values of it."""


def config_value(run: Path, key: str) -> float:
    """``key`` (dotted) in the run's resolved config, as a number (the rule above for the preview keys)."""
    node = run_config(run)
    if node is None:
        raise CurveError(f"curve: {run} has no .hydra/config.yaml (not a Hydra run dir)")
    if key in ENV_PREVIEW_KEYS and "lead_preview" not in ((node.get("env") or {}).get("obs") or []):
        return 0.0
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise CurveError(f"curve: {run}: no config key '{key}'")
        node = node[part]
    try:
        return float(node)
    except (TypeError, ValueError):
        raise CurveError(f"curve: {run}: '{key}' is {node!r}, not a number") from None


def curve_points(groups: list[dict], key: str) -> list[dict]:
    """The groups (``runs.group``) as points of the curve, sorted by x: each group with ``x`` added."""
    out = []
    for g in groups:
        xs = sorted({config_value(Path(r["run"]), key) for r in g["rows"]})
        if len(xs) > 1:
            raise CurveError(f"curve: setting '{g['setting']}' has runs at {key} = {xs}; group them apart")
        out.append({**g, "x": xs[0]})
    return sorted(out, key=lambda p: p["x"])


def _share(p: dict, oracle_saving: float | None) -> tuple[float, float]:
    if not oracle_saving:
        return math.nan, math.nan
    return p["fuel_saving_vs_human_pct_mean"] / oracle_saving, p["fuel_saving_vs_human_pct_ci95"] / oracle_saving


MAIN_FUEL_MODEL = "vt_micro"  # the rows' own fuel columns (fuel_saving_vs_human_pct): not repeated


def energy_models(points: list[dict]) -> list[str]:
    """The energy models (``fuel_models`` of the runs' rows: HBEFA4, FASTSim's vehicles, ...) besides
    VT-Micro that every run of every point was evaluated under, in the order the first run has them."""
    rows = [r for p in points for r in p["rows"]]
    if not rows:
        return []
    names = list((rows[0].get("fuel_models") or {}).keys())
    return [n for n in names if n != MAIN_FUEL_MODEL and all(n in (r.get("fuel_models") or {}) for r in rows)]


def energy_saving(p: dict, name: str) -> tuple[float, float]:
    """A point's saving vs the humans under energy model ``name``: mean and 95 % t-interval over its runs."""
    return ci95([float(r["fuel_models"][name]["saving_vs_human_pct"]) for r in p["rows"]])


def render_curve(points: list[dict], key: str, oracle_saving: float | None = None) -> str:
    """The curve as a markdown table: per point its seeds, the fuel saving (mean +- 95 % t-interval over
    seeds), its share of the oracle's saving (with an oracle row among the dirs), distance and jerk, and the
    saving under every other energy model all its runs were evaluated under (``energy_models``)."""
    f = lambda m, h, nd=2: f"{m:.{nd}f}" + ("" if not math.isfinite(h) else f" +- {h:.{nd}f}")  # noqa: E731
    others = energy_models(points)
    lines = [
        f"## Curve: against `{key}`" + (f" (the oracle saves {oracle_saving:.2f} %)" if oracle_saving else ""),
        "",
        f"| {key} | setting | n | fuel saving vs human % | share of oracle | distance vs human % | jerk med | collisions |"
        + "".join(f" {n} saving vs human % |" for n in others),
        "|---|---|---|---|---|---|---|---|" + "---|" * len(others),
    ]
    for p in points:
        sh, shh = _share(p, oracle_saving)
        lines.append(
            f"| {p['x']:g} | {p['setting']} | {p['n']} | "
            f"{f(p['fuel_saving_vs_human_pct_mean'], p['fuel_saving_vs_human_pct_ci95'])} | "
            f"{'-' if not math.isfinite(sh) else f(sh, shh, 3)} | "
            f"{p['distance_gap_vs_human_pct_mean']:+.2f} | {p['jerk_median_mean']:.3f} | "
            f"{sum(int(r.get('collisions') or 0) for r in p['rows'])} |"
            + "".join(f" {f(*energy_saving(p, n))} |" for n in others)
        )
    return "\n".join(lines) + "\n"


def plot_curve(points: list[dict], key: str, path: Path, oracle_saving: float | None = None) -> Path:
    """curve.png: the fuel saving (or its share of the oracle's) against x with 95 % intervals over seeds,
    and beside it the distance gap to the humans and the median jerk."""
    import matplotlib  # lazy: matplotlib and its Agg backend only when a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: as above

    xs = [p["x"] for p in points]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8))
    if oracle_saving:
        ys = [_share(p, oracle_saving) for p in points]
        axes[0].set_ylabel("share of the oracle's fuel saving")
    else:
        ys = [(p["fuel_saving_vs_human_pct_mean"], p["fuel_saving_vs_human_pct_ci95"]) for p in points]
        axes[0].set_ylabel("fuel saving vs human (%)")
    panels = [
        (axes[0], ys),
        (axes[1], [(p["distance_gap_vs_human_pct_mean"], p["distance_gap_vs_human_pct_ci95"]) for p in points]),
        (axes[2], [(p["jerk_median_mean"], p["jerk_median_ci95"]) for p in points]),
    ]
    for ax, vals in panels:
        m = [v[0] for v in vals]
        h = [0.0 if not math.isfinite(v[1]) else v[1] for v in vals]
        ax.errorbar(xs, m, yerr=h, fmt="o-", capsize=3)
        ax.set_xlabel(key)
        ax.grid(alpha=0.3)
    axes[1].set_ylabel("distance vs human (%)")
    axes[1].axhline(0.0, color="k", lw=0.8)
    axes[2].set_ylabel("median |jerk| (m/s³)")
    fig.suptitle(f"against {key}: mean over seeds, bars 95 % t-interval (n = {', '.join(str(p['n']) for p in points)})")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
