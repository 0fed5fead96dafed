"""Stress suite for the car-following policies.

Usage (from the repository root):

    python -m eco_torchrl.stress                                  # IDM behind the safety layer
    python -m eco_torchrl.stress safety=none                      # IDM alone
    python -m eco_torchrl.stress checkpoint=outputs/train/<run>   # a trained policy (best.pt), safety on
    python -m eco_torchrl.stress checkpoint=<run> safety=none n_per_family=200 'families=[cut_in,hard_brake]' hydra.run.dir=<dir>
    python -m eco_torchrl.stress checkpoint=<run> 'compare=[<run 2>,<run 3>]' seed=1001   # several policies, IDM once
    python -m eco_torchrl.stress mode=falsify [checkpoint=<run>] falsify.generations=20 falsify.method=random
    python -m eco_torchrl.stress --help

Any key of conf/stress.yaml can be overridden (Hydra syntax); also the env, reward, idm and
safety groups.  Families: stop_and_go, hard_brake, cut_in, cut_out, speed_range, long (10-minute
events), noise, initial_gap, and pull_away (not in the default list) (``eco_torchrl/data/scenarios.py``).

Writes to ``hydra.run.dir`` (default ``outputs/stress/<time>/``): ``stress.json`` (= ``metrics.json``),
``table.md``, ``config.yaml``, ``avoidable_collisions.npz`` (if any). A checkpoint's run also drives IDM
over the same scenarios (``idm/``) and adds the generalization block (the policy against IDM, per family;
``generalization=false``: not).  ``mode=falsify`` writes
``stress.json`` with the search's findings, ``summary.md``, and the worst cases as event files
``worst_cases/<family>.npz`` and ``worst_cases.npz``, which ``python evaluate.py data=files
'data.files=[<file>]'`` reads.  A bad key or value prints ``error: <key>: <why>`` and exits 2.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from omegaconf import OmegaConf

from ..env.safety import filter_params
from ..physics.platoon import humans_behind
from ..report.figures import plot_generalization
from ..stress import generalization as gen
from ..stress.falsify import run_falsify, summary_table
from ..stress.suite import Controller, markdown_table, run_suite, write_result
from .calibrate import platoon_driver
from .common import EXIT_INTERRUPTED, compose_tool, fail, reported, tool, typed


def load_config(argv: list[str]):
    """(the typed config, its run dir, the composed DictConfig); a bad one ends the tool with one error
    line (exit 2)."""
    raw, out = compose_tool("stress", argv)
    if raw.checkpoint:
        raw.policy = "checkpoint"
    cfg = typed(raw)
    if cfg.mode == "falsify" and cfg.falsify.method == "cmaes":
        try:
            import cmaes  # noqa: F401  # optional: the calibrate/stress extra (cmaes)
        except ImportError:
            fail("falsify.method: cmaes needs the cmaes package (pip install 'eco_torchrl[stress]'), or use random")
    return cfg, out, raw


def run_name(path) -> str:
    """A checkpoint's name in the generalization block: its run dir's last two path parts."""
    p = Path(path)
    p = p.parent if p.suffix == ".pt" else p
    return "/".join(p.parts[-2:])


@tool
def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help", "help") for a in argv):
        print(__doc__)
        return 0
    cfg, out, raw = load_config(argv)
    torch.set_flush_denormal(True)
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    with reported("checkpoint"):
        policy = (
            Controller.of_checkpoint(cfg.checkpoint) if cfg.policy == "checkpoint" else Controller("idm", idm=cfg.idm)
        )
    safety = filter_params(cfg.safety)
    string = None
    with reported("platoon.pattern"):
        k = humans_behind(cfg.platoon.pattern)
    if k:  # human drivers behind the model in every family
        string = (cfg.platoon, platoon_driver(cfg.platoon))
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(OmegaConf.to_yaml(raw, resolve=True))
    what = (
        f"policy {policy.name}{' ' + policy.checkpoint if policy.checkpoint else ''}, "
        f"safety {'on' if safety else 'off'}, seed {cfg.seed}"
    )
    try:
        if cfg.mode == "run":
            print(f"[stress] {len(cfg.families)} families x {cfg.n_per_family} scenarios; {what}; out {out}")
            result = run_suite(cfg, policy, safety, out, string=string)
            print(markdown_table(result))
            if cfg.generalization and cfg.policy == "checkpoint":
                results = {run_name(cfg.checkpoint): result}
                for k, ckpt in enumerate(cfg.compare):  # more policies over the same scenarios
                    print(f"[stress] compare: {ckpt} into {out / 'compare' / str(k)}")
                    with reported("compare"):
                        other = Controller.of_checkpoint(ckpt)
                    name = run_name(ckpt)
                    name = name if name not in results else f"{name} ({k + 1})"  # two runs of one name
                    results[name] = run_suite(cfg, other, safety, out / "compare" / str(k), string=string)
                print(f"[stress] generalization: IDM over the same scenarios into {out / 'idm'}")
                baseline = run_suite(cfg, Controller("idm", idm=cfg.idm), safety, out / "idm", string=string)
                result["generalization"] = gen.from_suites(results, baseline)
                write_result(out, result)
                md = gen.markdown(result["generalization"])
                (out / "table.md").write_text(markdown_table(result) + "\n" + md)
                plot_generalization(result["generalization"], out / "generalization.png")
                print(md)
        else:
            print(f"[stress] falsify ({cfg.falsify.method}) {list(cfg.falsify.families)}; {what}; out {out}")
            result = run_falsify(cfg, policy, safety, out)
            print(summary_table(result))
    except KeyboardInterrupt:
        print(f"\n[stress] interrupted; the families finished so far are in {out / 'stress.json'}")
        return EXIT_INTERRUPTED
    print(f"[stress] wrote {out / 'stress.json'}")
    return 0
