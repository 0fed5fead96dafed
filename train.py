"""Train EcoFollower (DDPG): python train.py [data=ngsim] [reward.w_fuel=2] [seed=1] [resume=<run dir>]"""

import hydra
from omegaconf import DictConfig

from eco_torchrl.apps.common import precheck  # (also registers the typed config schema)


@hydra.main(config_path="conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> float:
    """Returns the validation score of best.pt (never a test number): the objective of an Optuna sweep."""
    from eco_torchrl.apps.train import run_training  # lazy: the RL stack only once the config is valid

    score = run_training(cfg)["training"]["best_val_score"]
    return float("-inf") if score is None else float(score)


if __name__ == "__main__":
    precheck("config")  # the config validated before Hydra makes a run dir: one line and exit 2 if bad
    main()
