"""Evaluate models on the test split: python evaluate.py [data=ngsim] [policy=human|idm|all] [checkpoint=<path>]"""

import hydra
from omegaconf import DictConfig

from eco_torchrl.apps.common import precheck  # (also registers the typed config schema)


@hydra.main(config_path="conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from eco_torchrl.apps.evaluate import run_evaluation  # lazy: the models only once the config is valid

    run_evaluation(cfg)


if __name__ == "__main__":
    precheck("evaluate")  # the config validated before Hydra makes a run dir: one line and exit 2 if bad
    main()
