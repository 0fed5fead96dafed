"""python -m eco_torchrl.oracle [data=ngsim] [split=test] [oracle.solver=ipopt|torch] [oracle.gap_rule=safety|headway] ...

Writes outputs/oracle/<time>/: oracle_trajectories.pt (read by ``evaluate.py oracle=<run dir>``),
metrics.json (human, IDM and oracle rows; the ``oracle`` block: convergence, iterations, checks),
table.md, timing.json and events/ (per-event IPOPT results; the same run dir resumes with
``hydra.run.dir=<run dir>``).
"""

import hydra
from omegaconf import DictConfig

from ..config import CONF_DIR


@hydra.main(config_path=CONF_DIR, config_name="oracle", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from ..apps import run_dir
    from .run import run

    run(cfg, run_dir())


if __name__ == "__main__":
    main()
