"""``hydra/launcher=population``: a sweep's runs trained as populations (eco_torchrl/rl/population.py).

    python train.py -m --config-dir sweeps --config-name reward_ablation hydra/launcher=population

The jobs of the sweep that differ only in what a population's members may vary (the seed, the reward
weights, the run's name: ``eco_torchrl.apps.train.population_key``) form a group; each group is
trained as one population, at most ``hydra.launcher.max_size`` members at a time (a larger group is
split), every job into its own run dir exactly as a run alone writes it (with Hydra's ``.hydra/``
files). A job that shares its key with no other (another agent, data split or network width) runs
alone, through train.py's own task function as Hydra's basic launcher runs it. The launcher prints
the grouping first. A population keeps its last.pt and replay buffer in ``<sweep dir>/population_<k>``:
the same command, run again after a stop (SIGTERM saves every member), resumes each unfinished group
and skips the finished ones."""

import copy
import json
import logging
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import JobReturn, JobStatus, _save_config, configure_log, filter_overrides, run_job, setup_globals
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict

log = logging.getLogger(__name__)


@dataclass
class PopulationLauncherConf:
    _target_: str = "hydra_plugins.eco_torchrl_population.population_launcher.PopulationLauncher"
    max_size: int = 16  # the most members trained as one population (a larger group is split)
    # the joblib launcher's key, accepted so that a sweep file that sets it runs unchanged; a population is one
    # process, its groups run one after another (each with the sweep's threads)
    n_jobs: int = 1


ConfigStore.instance().store(
    group="hydra/launcher", name="population", node=PopulationLauncherConf, provider="eco_torchrl"
)


def group_jobs(keys: Sequence[str], max_size: int) -> list[list[int]]:
    """The jobs (by index) of each population: jobs of one key together, in order, in chunks of at most
    ``max_size``; groups in the order of their first job."""
    if max_size < 1:
        raise ValueError(f"hydra.launcher.max_size must be >= 1, got {max_size}")
    by_key: dict[str, list[int]] = {}
    for i, k in enumerate(keys):
        by_key.setdefault(k, []).append(i)
    return [g[i : i + max_size] for g in by_key.values() for i in range(0, len(g), max_size)]


class PopulationLauncher(Launcher):
    def __init__(self, max_size: int = 16, n_jobs: int = 1) -> None:
        self.max_size = int(max_size)
        self.config = None
        self.hydra_context = None
        self.task_function = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.hydra_context, self.task_function = config, hydra_context, task_function

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        from eco_torchrl.apps.common import sweep_identity
        from eco_torchrl.apps.train import population_key, run_population
        from eco_torchrl.rl.checkpoint import BUFFER_DIR

        setup_globals()
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        sweep_dir = Path(self.config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        jobs = []
        for i, overrides in enumerate(job_overrides):
            idx = initial_job_idx + i
            sc = self.hydra_context.config_loader.load_sweep_config(self.config, list(overrides))
            with open_dict(sc):
                sc.hydra.job.id = f"{sc.hydra.job.name}_{idx}"
                sc.hydra.job.num = idx
            jobs.append((list(overrides), sc))
        task_cfgs = [self._task_cfg(sc) for _, sc in jobs]
        groups = group_jobs([population_key(c) for c in task_cfgs], self.max_size)
        print(f"[eco_torchrl] population launcher: {len(jobs)} jobs in {len(groups)} groups (max_size {self.max_size})")
        for k, g in enumerate(groups):
            print(f"  group {k}: {len(g)} job(s): " + "; ".join(" ".join(jobs[i][0]) or "(defaults)" for i in g))
        results: list[Any] = [None] * len(jobs)
        for k, g in enumerate(groups):
            if len(g) == 1:  # alone: exactly as Hydra's basic launcher runs a job
                overrides, sc = jobs[g[0]]
                HydraConfig.instance().set_config(sc)
                results[g[0]] = run_job(
                    hydra_context=self.hydra_context,
                    task_function=self.task_function,
                    config=sc,
                    job_dir_key="hydra.sweep.dir",
                    job_subdir_key="hydra.sweep.subdir",
                )
                continue
            dirs = []
            for i in g:
                overrides, sc = jobs[i]
                d = Path(sc.hydra.sweep.dir) / str(sc.hydra.sweep.subdir)
                self._save_hydra_files(sc, overrides, d)
                dirs.append(d)
            group_dir = sweep_dir / f"population_{k}"
            (group_dir).mkdir(parents=True, exist_ok=True)
            (group_dir / "members.json").write_text(json.dumps([str(d) for d in dirs], indent=1))
            if all((d / "metrics.json").is_file() for d in dirs) and not (group_dir / "last.pt").is_file():
                print(f"[eco_torchrl] group {k}: every run finished, skipped")
                outs = [json.loads((d / "metrics.json").read_text()) for d in dirs]
            else:
                HydraConfig.instance().set_config(jobs[g[0]][1])
                sweeps = [sweep_identity(jobs[i][1].hydra) for i in g]
                outs = run_population([task_cfgs[i] for i in g], dirs, group_dir, sweeps)
                (group_dir / "last.pt").unlink(missing_ok=True)  # finished: a rerun skips the group
                for b in (BUFFER_DIR, BUFFER_DIR + ".old", BUFFER_DIR + ".tmp"):
                    shutil.rmtree(group_dir / b, ignore_errors=True)
            for i, d, out in zip(g, dirs, outs):
                overrides, sc = jobs[i]
                score = out.get("training", {}).get("best_val_score")
                results[i] = JobReturn(
                    overrides=overrides,
                    cfg=task_cfgs[i],
                    hydra_cfg=sc,
                    working_dir=str(d),
                    task_name=sc.hydra.job.name,
                    status=JobStatus.COMPLETED,
                    _return_value=float("-inf") if score is None else float(score),
                )
        return results

    @staticmethod
    def _task_cfg(sc: DictConfig) -> DictConfig:
        cfg = copy.deepcopy(sc)  # (keeps the typed schema, as Hydra hands a job its config)
        with open_dict(cfg):
            del cfg["hydra"]
        return cfg

    @staticmethod
    def _save_hydra_files(sc: DictConfig, overrides: list, d: Path) -> None:
        """What Hydra's ``run_job`` writes into a job's dir: ``.hydra/config.yaml``, ``hydra.yaml``,
        ``overrides.yaml``."""
        out = d / str(sc.hydra.output_subdir)
        out.mkdir(parents=True, exist_ok=True)
        _save_config(PopulationLauncher._task_cfg(sc), "config.yaml", out)
        _save_config(OmegaConf.masked_copy(sc, "hydra"), "hydra.yaml", out)
        _save_config(OmegaConf.create(list(filter_overrides(overrides))), "overrides.yaml", out)
