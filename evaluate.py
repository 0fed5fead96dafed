"""Evaluate models on the test split: python evaluate.py [data=ngsim] [policy=human|idm|all] [checkpoint=<path>]"""

import hydra
from omegaconf import DictConfig

import eco_torchrl.apps.config  # noqa: F401  (registers the typed config schema)
from eco_torchrl.apps.evaluate import run_evaluation


@hydra.main(config_path="conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run_evaluation(cfg)


if __name__ == "__main__":
    main()
