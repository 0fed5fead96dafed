"""The paper's figures from one command:

    python -m eco_torchrl.report figures <run dir> [--out DIR] [--split test] [--seed 0] [--threads N]
    python -m eco_torchrl.report figures data=ngsim [checkpoint=<train run>] [other evaluate overrides]

A run dir (train or evaluate: it has config.yaml or .hydra/config.yaml) reuses its config; a
train dir (best.pt / last.pt) is the EcoFollower policy. Otherwise the arguments are overrides
of the evaluate config: the models are the humans and IDM, plus EcoFollower with checkpoint=.
Every trajectory is re-run through the project's env (the safety config group as configured)
and Table 1 is a fresh evaluation of them. Writes <out>/fig1_data.png, fig2_ttc.png,
fig3_training_curve.png (train runs), fig4_jerk.png, fig4_headway.png, fig5_fuel.png,
fig6_event.png, fig7_generalization.png (a run whose metrics.json has the generalization block:
train.py, evaluate.py generalization=true), fig8_table1.png (Table 1 as a chart), fig9_fuel_map.png
(VT-Micro over speed and acceleration, each model's states on it), fig10_string.png (a time-space
diagram of the policy, or IDM, and five human drivers behind it on the chosen event),
fig11_scenarios.png (one scenario of each stress family) and report.md (default out: <run dir>/figures,
or ./figures).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from ..data import build_splits
from ..env.rollout import model_trajectories
from ..env.safety import filter_params
from ..evaluation.results import (
    evaluate_trajectories,
    is_paper_reference,
    markdown_table,
)
from ..params import SUITE_FAMILIES
from ..physics.platoon import simulate_behind
from ..report.figures import (
    FIGS,
    INDICATORS,
    indicator_series,
    plot_data,
    plot_distribution,
    plot_event,
    plot_fuel_map,
    plot_generalization,
    plot_scenarios,
    plot_string,
    plot_table1,
    training_curve,
)
from ..rl.policy import load_policy
from ..stress.suite import family_events
from .calibrate import platoon_driver
from .common import checked, fail, reported, tool
from .config import SCHEMAS, compose, load


def typed_saved(raw):
    """A config read back from a run dir (train's or evaluate's) as its dataclasses."""
    schema = SCHEMAS["config"] if "agent" in raw else SCHEMAS["evaluate"]
    with reported("target"):
        return load(OmegaConf.merge(OmegaConf.structured(schema), raw))


def resolve(target: list[str]):
    """(cfg, run dir or None, checkpoint or None) of a run dir or of evaluate overrides."""
    if len(target) == 1 and "=" not in target[0]:
        run = Path(target[0])
        cf = next((p for p in (run / "config.yaml", run / ".hydra" / "config.yaml") if p.is_file()), None)
        if cf is None:
            fail(f"target: {run}: no config.yaml or .hydra/config.yaml (a train or evaluate run dir is expected)")
        cfg = OmegaConf.load(cf)
        ckpt = run if any((run / n).is_file() for n in ("best.pt", "last.pt")) else cfg.get("checkpoint")
        return cfg, run, ckpt
    with reported():  # an unknown key or option, a wrong type: one line
        cfg = compose("evaluate", target)
    cfg = checked(cfg)
    return cfg, None, cfg.get("checkpoint")


def saved_generalization(run: Path | None) -> dict | None:
    """The generalization block of a run dir's metrics.json (train.py; evaluate.py generalization=true)."""
    f = run / "metrics.json" if run is not None else None
    if f is None or not f.is_file():
        return None
    return json.loads(f.read_text()).get("generalization")


@tool
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eco_torchrl.report figures", description=__doc__.splitlines()[0])
    ap.add_argument("target", nargs="+", help="a run dir, or evaluate overrides such as data=ngsim checkpoint=<run>")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--split", default=None, help="events to use (default: the config's split, else test)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the choice of the one event (Fig. 1, 6)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch default)")
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    raw, run, ckpt = resolve(a.target)
    cfg = typed_saved(raw)
    out = a.out or ((run / "figures") if run is not None else Path("figures"))
    out.mkdir(parents=True, exist_ok=True)
    split = a.split or raw.get("split") or "test"
    with reported("data"):
        splits = build_splits(cfg.data)
        es = splits.get(split)
    safety = filter_params(cfg.safety)
    print(f"[eco_torchrl] {splits.describe()}; figures on '{split}' ({len(es)} events) -> {out}")
    trajs = {"human": model_trajectories("human", es, cfg.env, cfg.reward)}
    trajs["idm"] = model_trajectories("idm", es, cfg.env, cfg.reward, cfg.idm, safety=safety)
    if ckpt:
        with reported("checkpoint"):
            policy, _ = load_policy(ckpt)
        trajs["ecofollower"] = model_trajectories("ecofollower", es, cfg.env, cfg.reward, safety=safety, policy=policy)
    print(f"[eco_torchrl] trajectories of {', '.join(trajs)} done; plotting")
    result = evaluate_trajectories(
        trajs,
        cfg.env,
        es,
        splits.data,
        splits.split,
        paper_reference=is_paper_reference(splits.split, splits.data, split),
        safety=safety is not None,
    )
    series = {m: indicator_series(t, cfg.env) for m, t in trajs.items()}
    event = int(np.random.default_rng(a.seed).integers(len(es)))
    written = {}
    plot_data(es, event, out / "fig1_data.png", cfg.env.dt)
    written["Fig. 1: data statistics and one random event"] = "fig1_data.png"
    for key, fname in FIGS.items():
        plot_distribution(series, key, out / fname)
        written[f"Fig. {fname[3]}: distribution of {INDICATORS[key][0]}"] = fname
    if run is not None and training_curve(run, out / "fig3_training_curve.png"):
        written["Fig. 3: training curve"] = "fig3_training_curve.png"
    plot_event(series, trajs, event, es.names[event], out / "fig6_event.png", cfg.env.dt)
    written[f"Fig. 6: the four indicators over time on event {es.names[event]}"] = "fig6_event.png"
    plot_table1(result, out / "fig8_table1.png")
    written["Fig. 8: Table 1 as a chart: fuel saving, per km, and distance against the humans"] = "fig8_table1.png"
    plot_fuel_map(cfg.env, out / "fig9_fuel_map.png", trajs)
    written["Fig. 9: VT-Micro's fuel rate over speed and acceleration, with the states each model visits"] = (
        "fig9_fuel_map.png"
    )
    lead = "ecofollower" if "ecofollower" in trajs else "idm"  # the string of five human drivers behind it
    one = {k: v[event] for k, v in trajs[lead].items()}
    driver = platoon_driver(cfg.platoon)
    behind = simulate_behind(
        one["v"][None], one["length"][None], 5, cfg.platoon, driver, cfg.env.dt, cfg.env.gap_update
    )
    plot_string(
        one,
        {k: behind[k][0] for k in ("v", "gap")},
        es.names[event],
        out / "fig10_string.png",
        cfg.env.dt,
    )
    written[f"Fig. 10: time-space diagram of {lead} and five human drivers behind it, event {es.names[event]}"] = (
        "fig10_string.png"
    )
    plot_scenarios(
        {f: family_events(f, 1, 0, cfg.env) for f in SUITE_FAMILIES}, out / "fig11_scenarios.png", cfg.env.dt
    )
    written["Fig. 11: one scenario of each stress family (the leader's speed)"] = "fig11_scenarios.png"
    block = saved_generalization(run)
    if block is not None:
        plot_generalization(block, out / "fig7_generalization.png")
        written["Fig. 7: generalization, the policy against IDM per stress family"] = "fig7_generalization.png"
    lines = [
        f"# Figures: {run if run is not None else ' '.join(a.target)}",
        "",
        f"Models: {', '.join(trajs)}; {len(es)} '{split}' events; one event chosen with seed {a.seed}.",
        "",
        "## Table 1",
        "",
        markdown_table(result),
    ]
    if "Fig. 3: training curve" not in written:
        lines += ["(Fig. 3 needs a train run dir with episodes.csv; none here.)", ""]
    for cap, fname in sorted(written.items(), key=lambda kv: int(kv[1][3:].split("_")[0])):
        lines += [f"## {cap}", "", f"![{cap}]({fname})", ""]
    (out / "report.md").write_text("\n".join(lines))
    print(f"[eco_torchrl] wrote {len(written)} figures and {out / 'report.md'}")
    return 0
