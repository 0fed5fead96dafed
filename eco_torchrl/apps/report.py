"""Summarise runs: python -m eco_torchrl.report <dir> [<dir> ...] [--model ecofollower] [--out summary.md]

Finds every metrics.json under the given directories (single runs or Hydra multirun
sweeps), prints one row per run (with its command-line overrides) and the mean, std,
min and max over runs of each metric; groups the runs by setting (their overrides minus
``seed=``) with the mean and its 95 % Student-t confidence interval over seeds and n;
``--compare A B``: the paired difference of two settings (runs paired by seed) with its interval;
``--against B``: every other setting paired against B (an ablation against its default); lists every job dir without a metrics.json as
FAILED/UNFINISHED; the generalization blocks per setting (the policy against IDM per stress family);
writes summary.md, summary.csv and the trade-off plots
tradeoff_{jerk,headway,ttc}.png (into the first dir, or beside --out).

``python -m eco_torchrl.report strings <dirs>``: the string's saving against penetration (evaluations with
``platoon.pattern``, e.g. ``sweeps/penetration.yaml``).
``python -m eco_torchrl.report distance <dirs>``: fuel against distance, every controller family, and each
row's share of the oracle's ceiling at its own distance (``report/distance.py``).
``python -m eco_torchrl.report select <dirs>``: candidate defaults judged by the selection rule on validation
data (several energy models, the string behind, the stress families: ``report/select.py``).
``python -m eco_torchrl.report figures <run dir | data overrides>``: the paper's figures
(see ``eco_torchrl.report.figures``). ``python -m eco_torchrl.report pretrained <run dir>``: the run's
best.pt as the package's pickle-free policy (``checkpoint=pretrained``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..report.curve import CurveError, curve_points, plot_curve, render_curve
from ..report.distance import distance_points, group_points, plot_distance, render_distance, with_shares, write_rows
from ..report.runs import (
    AGAINST_KEYS,
    STRING_KEYS,
    collect,
    find_setting,
    generalization_groups,
    group,
    reference_points,
    render,
    render_against,
    render_compare,
    render_generalization,
    render_groups,
    unfinished_jobs,
    write_csv,
)
from ..report.select import RULE, SelectError, collect_judged, group_judged, render_judged
from ..report.strings import collect_strings, plot_amplification, plot_time_space, render_strings, write_strings
from ..report.tradeoff import plot_tradeoffs
from ..rl.policy import PRETRAINED, save_pretrained
from .common import fail, reported, tool
from .figures import main as figures_main


def pretrained_main(argv: list) -> int:
    """``report pretrained <run dir> [--out F]``: the run's best.pt as the package's pickle-free policy file
    (``checkpoint=pretrained``), with its test row of metrics.json as the numbers it gives."""
    ap = argparse.ArgumentParser(prog="python -m eco_torchrl.report pretrained")
    ap.add_argument("run", type=Path)
    ap.add_argument("--out", type=Path, default=PRETRAINED)
    a = ap.parse_args(argv)
    m = a.run / "metrics.json"
    if not m.is_file():
        fail(f"run: {a.run} has no metrics.json (a finished training run dir is expected)")
    result = json.loads(m.read_text())
    row = result["models"]["ecofollower"]
    about = {
        "run": str(a.run),
        "data": result.get("data"),
        "seed": result.get("training", {}).get("seed"),
        "test_row": {k: v for k, v in row.items() if isinstance(v, (int, float))},
    }
    with reported("run"):
        out = save_pretrained(a.run, a.out, about)
    print(f"[eco_torchrl] wrote {out} ({out.stat().st_size / 1e3:.0f} kB): python evaluate.py checkpoint=pretrained")
    return 0


def strings_main(argv: list) -> int:
    """``report strings <dirs> [--out DIR]``: the string's saving against penetration (``report/strings.py``)."""
    ap = argparse.ArgumentParser(prog="python -m eco_torchrl.report strings")
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument(
        "--out", type=Path, help="where strings.md, strings.csv and strings.png go (default: the first dir)"
    )
    ap.add_argument(
        "--event",
        default=None,
        help="also a time-space diagram of this event (index or name) of "
        "each dir's trajectories.npz (evaluate.py save_trajectories=true), and the amplification plot",
    )
    a = ap.parse_args(argv)
    if a.event is not None:
        for d in a.dirs:
            npz, m = d / "trajectories.npz", d / "metrics.json"
            if not npz.is_file() or not m.is_file():
                fail(f"--event: {d} has no trajectories.npz and metrics.json (evaluate.py ... save_trajectories=true)")
            ev = int(a.event) if str(a.event).isdigit() else str(a.event)
            with reported("--event"):
                try:
                    p1 = plot_time_space(npz, (a.out or d) / f"time_space_{a.event}.png", ev)
                except (ValueError, IndexError) as e:
                    fail(f"--event: {a.event} is not an event of {npz} ({e})")
            p2 = plot_amplification(m, (a.out or d) / "amplification.png")
            print(f"[eco_torchrl] wrote {p1} and {p2}")
        return 0
    rows = collect_strings(a.dirs)
    if not rows:
        fail(
            f"dirs: no metrics.json with a platoon block under {', '.join(map(str, a.dirs))} "
            "(evaluate.py 'platoon.pattern=av human*5', or sweeps/penetration.yaml)"
        )
    paths = write_strings(rows, a.out or a.dirs[0])
    print(render_strings(rows))
    print(f"[eco_torchrl] wrote {', '.join(map(str, paths))}")
    return 0


def _setting(groups: list[dict], key: str, name: str) -> dict:
    """The setting ``name`` of ``--<key>`` (``find_setting``); none: a clear error listing the settings."""
    try:
        return find_setting(groups, name)
    except KeyError:
        fail(
            f"{key}: no setting '{name}' (the settings: "
            + "; ".join(f"S{i + 1} {g['setting']}" for i, g in enumerate(groups))
            + ")"
        )


def distance_main(argv: list) -> int:
    """``report distance <dirs> [--out DIR] [--mark SETTING]``: the fuel-distance trade-off of every row of
    every run under the dirs and each row's share of the ceiling at its own distance (``report/distance.py``)."""
    ap = argparse.ArgumentParser(prog="python -m eco_torchrl.report distance")
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument(
        "--out", type=Path, help="where distance.md, distance.csv and distance.png go (default: the first dir)"
    )
    ap.add_argument("--mark", default="(defaults)", help="the RL setting marked as the default (default: %(default)s)")
    a = ap.parse_args(argv)
    missing = [d for d in a.dirs if not d.exists()]
    if missing:
        fail(f"dirs: not found: {', '.join(map(str, missing))}")
    groups = with_shares(group_points(distance_points(a.dirs)))
    if not groups:
        fail(f"dirs: no metrics.json with a distance under {', '.join(map(str, a.dirs))}")
    out = a.out or a.dirs[0]
    out.mkdir(parents=True, exist_ok=True)
    text = render_distance(groups, a.mark) + "\n![fuel against distance](distance.png)\n"
    (out / "distance.md").write_text(text)
    write_rows(out / "distance.csv", groups)
    plot_distance(groups, out / "distance.png", a.mark)
    print(text)
    print(f"[eco_torchrl] wrote {out / 'distance.md'}, distance.csv and distance.png")
    return 0


def select_main(argv: list) -> int:
    """``report select <dirs> [--against SETTING] [--out F]``: every validation evaluation under the dirs judged
    by the selection rule, per setting over its seeds (``report/select.py``)."""
    ap = argparse.ArgumentParser(prog="python -m eco_torchrl.report select")
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--against", metavar="SETTING", help="pair every setting's score with this one's, by seed")
    ap.add_argument("--out", type=Path, help="select.md and select.json (default: in the first dir)")
    a = ap.parse_args(argv)
    missing = [d for d in a.dirs if not d.exists()]
    if missing:
        fail(f"dirs: not found: {', '.join(map(str, missing))}")
    try:
        rows = collect_judged(a.dirs)
    except SelectError as e:
        fail(f"dirs: {e}")
    if not rows:
        fail(f"dirs: no validation evaluation under {', '.join(map(str, a.dirs))} (sweeps/select.yaml makes them)")
    groups = group_judged(rows)
    if a.against and not any(g["setting"] == a.against for g in groups):
        fail(f"against: no setting {a.against!r} (the settings: {'; '.join(g['setting'] for g in groups)})")
    text = render_judged(groups, a.against)
    out = a.out or a.dirs[0] / "select.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    out.with_suffix(".json").write_text(json.dumps({"rule": RULE, "runs": rows}, indent=2))
    print(text)
    print(f"[eco_torchrl] wrote {out} and {out.with_suffix('.json')}")
    return 0


@tool
def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "select":
        return select_main(argv[1:])
    if argv and argv[0] == "distance":
        return distance_main(argv[1:])
    if argv and argv[0] == "figures":
        return figures_main(argv[1:])
    if argv and argv[0] == "pretrained":
        return pretrained_main(argv[1:])
    if argv and argv[0] == "strings":
        return strings_main(argv[1:])
    ap = argparse.ArgumentParser(prog="python -m eco_torchrl.report", description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--model", default="ecofollower")
    ap.add_argument("--out", type=Path, help="summary.md path (summary.csv and the plots go beside it)")
    ap.add_argument(
        "--compare",
        nargs=2,
        metavar=("A", "B"),
        help="a paired comparison of two settings (their labels S<i> or their overrides): A - B per seed",
    )
    ap.add_argument(
        "--against",
        metavar="B",
        help="every other setting paired by seed against setting B (an ablation against its default)",
    )
    ap.add_argument(
        "--curve",
        metavar="KEY",
        help="the settings against one config key's value (e.g. env.preview_s: the value-of-information curve): "
        "curve.md and curve.png beside summary.md; an oracle run dir among the dirs adds the share of its saving",
    )
    a = ap.parse_args(argv)
    missing = [d for d in a.dirs if not d.exists()]
    if missing:
        fail(f"dirs: not found: {', '.join(map(str, missing))}")
    rows = collect(a.dirs, a.model)
    failed = unfinished_jobs(a.dirs)
    gen = generalization_groups(a.dirs, a.model)
    if not rows and not failed and not gen:
        fail(f"dirs: no metrics.json with model '{a.model}' under {', '.join(map(str, a.dirs))}")
    groups, refs = group(rows), reference_points(a.dirs)
    n_json = sum(1 for d in a.dirs for _ in Path(d).rglob("metrics.json"))
    text = (
        (render(rows, a.model) if rows else f"0 runs with model `{a.model}`\n")
        + "\n"
        + render_groups(groups, refs, failed, a.model)
    )
    text += render_generalization(gen)
    if a.compare:
        sa, sb = (_setting(groups, "compare", x) for x in a.compare)
        text += "\n" + render_compare(sa, sb, a.model)
    if a.against:
        strings = any("string_saving_pct" in r for r in rows)  # runs with a platoon block: its numbers too
        keys = AGAINST_KEYS + [k for k, _ in STRING_KEYS] if strings else AGAINST_KEYS
        text += "\n" + render_against(groups, _setting(groups, "against", a.against), a.model, keys)
    if n_json > len(rows):
        text += f"\n{n_json - len(rows)} finished run(s) have no `{a.model}` row (baseline-only evaluations): reference rows only.\n"
    out = a.out or (a.dirs[0] / "summary.md")
    out.parent.mkdir(parents=True, exist_ok=True)
    write_csv(out.with_suffix(".csv"), groups, refs, failed)
    if groups:
        pngs, fronts = plot_tradeoffs(groups, refs, out.parent)
        text += (
            "\n## Trade-offs (fuel saving larger; jerk smaller; headway and TTC larger)\n\n"
            + "\n".join(f"- Pareto front, fuel saving vs {k}: {', '.join(v)}" for k, v in fronts.items())
            + "\n\n"
            + "\n".join(f"![{p.stem}]({p.name})" for p in pngs)
            + "\n"
        )
    if a.curve:
        try:
            points = curve_points(groups, a.curve)
        except CurveError as e:
            fail(str(e))
        savings = {round(m["fuel_saving_vs_human_pct"], 6) for m in refs.get("oracle", [])}
        if len(savings) > 1:
            fail(f"curve: the dirs hold oracle rows of different savings {sorted(savings)}: give one oracle run")
        oracle = savings.pop() if savings else None
        curve_md = render_curve(points, a.curve, oracle)
        (out.parent / "curve.md").write_text(curve_md)
        plot_curve(points, a.curve, out.parent / "curve.png", oracle)
        text += "\n" + curve_md + "\n![curve](curve.png)\n"
    out.write_text(text)
    print(text)
    print(f"[eco_torchrl] wrote {out}, {out.with_suffix('.csv')}" + (" and the trade-off plots" if groups else ""))
    return 0
