"""Stress suite for the car-following policies.

Usage (from the repository root):

    python -m eco_torchrl.stress                                  # IDM behind the safety layer
    python -m eco_torchrl.stress safety=none                      # IDM alone
    python -m eco_torchrl.stress checkpoint=outputs/train/<run>   # a trained policy (best.pt), safety on
    python -m eco_torchrl.stress checkpoint=<run> safety=none n_per_family=200 'families=[cut_in,hard_brake]'
    python -m eco_torchrl.stress mode=falsify [checkpoint=<run>] falsify.generations=20 falsify.method=random
    python -m eco_torchrl.stress --help

Any key of conf/stress.yaml can be overridden (Hydra syntax); also the env, reward, idm and
safety groups.  Families: stop_and_go, hard_brake, cut_in, cut_out, speed_range, long (10-minute
events), noise, initial_gap (``eco_torchrl/stress/scenarios.py``).

Writes to ``out`` (default ``outputs/stress/<time>/``): ``stress.json`` (= ``metrics.json``),
``table.md``, ``config.yaml``, ``avoidable_collisions.npz`` (if any).  ``mode=falsify`` writes
``stress.json`` with the search's findings, ``summary.md``, and the worst cases as event files
``worst_cases/<family>.npz`` and ``worst_cases.npz``, which ``python evaluate.py data=files
'data.files=[<file>]'`` reads.  A bad key or value prints ``error: <key>: <why>`` and exits 2.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path


def _config_error(e: Exception) -> str:
    cause = e
    while cause.__cause__ is not None and not getattr(cause, "full_key", None):
        cause = cause.__cause__
    key = getattr(cause, "full_key", None) or "overrides"
    msg = str(getattr(cause, "msg", None) or cause).strip().splitlines()[0]
    return f"{key}: {msg}"


def load_config(argv: list[str]):
    """The composed, checked config; raises SystemExit(2) with one error line on a bad one."""
    from ..apps import fail
    from ..config import compose
    from .scenarios import check_families
    from . import suite  # noqa: F401  (registers stress_schema)

    try:
        cfg = compose("stress", argv)
    except Exception as e:  # Hydra / OmegaConf composition or validation errors
        fail(_config_error(e))
    if cfg.checkpoint:
        cfg.policy = "checkpoint"
    checks = [
        ("policy", cfg.policy in ("idm", "checkpoint"), f"unknown policy '{cfg.policy}' (choose idm or checkpoint)"),
        ("checkpoint", cfg.policy != "checkpoint" or bool(cfg.checkpoint),
         "policy=checkpoint needs checkpoint=<run dir or .pt file>"),
        ("mode", cfg.mode in ("run", "falsify"), f"unknown mode '{cfg.mode}' (choose run or falsify)"),
        ("n_per_family", cfg.n_per_family >= 1, f"must be >= 1, got {cfg.n_per_family}"),
        ("threads", cfg.threads >= 0, f"must be >= 0, got {cfg.threads}"),
        ("falsify.method", cfg.falsify.method in ("cmaes", "random"),
         f"unknown method '{cfg.falsify.method}' (choose cmaes or random)"),
        ("falsify.generations", cfg.falsify.generations >= 1, f"must be >= 1, got {cfg.falsify.generations}"),
        ("falsify.popsize", cfg.falsify.popsize >= 2, f"must be >= 2, got {cfg.falsify.popsize}"),
        ("falsify.sigma", cfg.falsify.sigma > 0, f"must be > 0, got {cfg.falsify.sigma}"),
        ("falsify.worst", cfg.falsify.worst >= 1, f"must be >= 1, got {cfg.falsify.worst}"),
    ]
    for key, ok, why in checks:
        if not ok:
            fail(f"{key}: {why}")
    for key in ("families", "falsify.families"):
        try:
            check_families(cfg.families if key == "families" else cfg.falsify.families)
        except ValueError as e:
            fail(f"{key}: {e}")
    if cfg.mode == "falsify" and cfg.falsify.method == "cmaes":
        try:
            import cmaes  # noqa: F401
        except ImportError:
            fail("falsify.method: cmaes needs the cmaes package (pip install 'eco_torchrl[stress]'), or use random")
    return cfg


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help", "help") for a in argv):
        print(__doc__)
        return 0
    cfg = load_config(argv)

    import torch
    from omegaconf import OmegaConf

    from ..apps import fail
    from ..env.safety import safety_params
    from .suite import Policy, markdown_table, run_suite

    torch.set_flush_denormal(True)
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    try:
        policy = Policy.from_cfg(cfg)
    except Exception as e:  # TrainingError: missing or unreadable checkpoint
        fail(f"checkpoint: {e}")
    safety = safety_params(cfg.safety)
    out = Path(cfg.out) if cfg.out else Path("outputs/stress") / time.strftime("%Y-%m-%d_%H-%M-%S")
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    what = f"policy {policy.name}{' ' + policy.checkpoint if policy.checkpoint else ''}, " \
           f"safety {'on' if safety else 'off'}, seed {cfg.seed}"
    try:
        if cfg.mode == "run":
            print(f"[stress] {len(cfg.families)} families x {cfg.n_per_family} scenarios; {what}; out {out}")
            result = run_suite(cfg, policy, safety, out)
            print(markdown_table(result))
        else:
            from .falsify import run_falsify, summary_table

            print(f"[stress] falsify ({cfg.falsify.method}) {list(cfg.falsify.families)}; {what}; out {out}")
            result = run_falsify(cfg, policy, safety, out)
            print(summary_table(result))
    except KeyboardInterrupt:
        print(f"\n[stress] interrupted; the families finished so far are in {out / 'stress.json'}")
        return 130
    print(f"[stress] wrote {out / 'stress.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
