"""What the top-level Hydra apps (train.py, evaluate.py) run."""

from __future__ import annotations

import sys
from pathlib import Path

from omegaconf import DictConfig

from .data import DataError, build_splits
from .evaluation import evaluate_trajectories, markdown_table, model_trajectories, write_outputs
from .physics import IDMParams


def run_dir() -> Path:
    from hydra.core.hydra_config import HydraConfig

    return Path(HydraConfig.get().runtime.output_dir)


def fail(msg: str) -> None:
    print(f"error: {msg}", file=sys.stderr)
    raise SystemExit(2)


def run_evaluation(cfg: DictConfig) -> dict:
    try:
        splits = build_splits(cfg.data)
        es = splits.get(cfg.split)
    except DataError as e:
        fail(str(e))
    print(f"[eco_torchrl] {splits.describe()}; evaluating on '{cfg.split}' ({len(es)} events)")
    wanted = {"all": ["human", "idm"], "human": ["human"], "idm": ["idm"], "checkpoint": ["human", "idm"]}
    if cfg.policy not in wanted:
        fail(f"unknown policy '{cfg.policy}' (choose human, idm, all or checkpoint)")
    # every model is driven through the same batched env; the human row replays the recorded accelerations
    trajs = {name: model_trajectories(name, es, cfg.env, cfg.reward, IDMParams(**cfg.idm)) for name in ["human", *wanted[cfg.policy][1:]]}
    result = evaluate_trajectories(trajs, cfg.env, es, splits.data, splits.split)
    if cfg.policy == "human":
        result["models"] = {"human": result["models"]["human"]}
    path = write_outputs(run_dir(), result)
    print(markdown_table(result))
    print(f"[eco_torchrl] wrote {path} and table.md")
    return result
