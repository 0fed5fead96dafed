"""Train EcoFollower (DDPG): python train.py [data=ngsim] [reward.w_fuel=2] [seed=1] [resume=<run dir>]"""

import hydra
from omegaconf import DictConfig

import eco_torchrl.apps.config  # noqa: F401  (registers the typed config schema)
from eco_torchrl.apps.train import run_training


@hydra.main(config_path="conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> float:
    """Returns the validation score of best.pt (never a test number): the objective of an Optuna sweep."""
    score = run_training(cfg)["training"]["best_val_score"]
    return float("-inf") if score is None else float(score)


if __name__ == "__main__":
    main()
