"""What the top-level Hydra apps (train.py, evaluate.py) run."""

from __future__ import annotations

import json

import sys
from pathlib import Path

from omegaconf import DictConfig

from .config import ConfigError, validate
from .data import DataError, build_splits, load_all
from .evaluation import evaluate_trajectories, markdown_table, model_trajectories, write_outputs
from .physics import IDMParams


def run_dir() -> Path:
    from hydra.core.hydra_config import HydraConfig

    return Path(HydraConfig.get().runtime.output_dir)


def fail(msg: str) -> None:
    print(f"error: {msg}", file=sys.stderr)
    raise SystemExit(2)


def checked(cfg: DictConfig) -> DictConfig:
    """``cfg`` after ``config.validate``; a bad value ends the app with ``error: <key>: <why>`` (exit 2)."""
    try:
        validate(cfg)
    except ConfigError as e:
        fail(str(e))
    return cfg


def cli_overrides() -> list[str]:
    """The overrides the user gave on the command line (none outside a Hydra app)."""
    from hydra.core.hydra_config import HydraConfig

    return list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []


def override_key(o: str) -> str:
    """``data.n_events`` of ``+data.n_events=80``, ``data`` of ``data=ngsim``, ``x`` of ``~x``."""
    return o.lstrip("+~").split("=", 1)[0].split("@", 1)[0]


def compare_models(cfg: DictConfig, splits, es, baselines: list[str], checkpoint=None, subset: str = "test") -> dict:
    """Drive the baselines (and the policy in ``checkpoint``, as ``ecofollower``) through the same
    batched env over ``es``; the result has metrics.json's shape. The human row replays the
    recorded accelerations."""
    from .env.safety import safety_params

    from .fuel_report import add_fuel_models, resolve_fuel_models

    safety = safety_params(cfg.get("safety"))
    mpc = None
    if "mpc" in baselines:  # built first: a bad mpc config fails before anything runs
        from .control.mpc import MPCParams, mpc_policy

        try:
            mpc = mpc_policy(MPCParams.from_cfg(cfg.mpc), cfg.env, es)
        except ValueError as e:
            fail(str(e))
        mpc.progress_every = 100
    trajs = {name: model_trajectories(name, es, cfg.env, cfg.reward, IDMParams(**cfg.idm), safety=safety)
             for name in baselines if name != "mpc"}
    extra = {}
    if mpc is not None:
        from .evaluation import env_trajectories

        trajs[cfg.mpc.name] = env_trajectories(es, mpc, cfg.env, cfg.reward, safety=safety)
        extra[cfg.mpc.name] = mpc.summary(trajs[cfg.mpc.name]["length"])
    for name in cfg.get("idm_extra") or []:  # e.g. the IDM calibrated here (python -m eco_torchrl.calibrate)
        from .calibrate import load_idm

        try:
            p = load_idm(str(name))
        except ValueError as e:
            fail(f"idm_extra: {e}")
        trajs[f"idm:{name}"] = model_trajectories("idm", es, cfg.env, cfg.reward, p, safety=safety)
    if checkpoint:
        from .checkpoint import TrainingError
        from .evaluation import load_policy

        try:
            policy, tcfg = load_policy(checkpoint)
        except TrainingError as e:
            fail(str(e))
        if (tcfg.env.a_min, tcfg.env.a_max) != (cfg.env.a_min, cfg.env.a_max):
            print(f"[eco_torchrl] note: the policy was trained with action bounds [{tcfg.env.a_min}, {tcfg.env.a_max}]")
        trajs["ecofollower"] = model_trajectories("ecofollower", es, cfg.env, cfg.reward, safety=safety, policy=policy)
    if cfg.get("oracle"):  # a fuel-optimal oracle run (python -m eco_torchrl.oracle), replayed through the env
        from .oracle.trajectories import OracleFileError, oracle_trajectories

        try:
            trajs["oracle"] = oracle_trajectories(cfg.oracle, es, cfg.env, cfg.reward)
        except OracleFileError as e:
            fail(f"oracle: {e}")
    paper = splits.split == "paper" and subset == "test" and splits.data.startswith("ngsim")
    result = evaluate_trajectories(trajs, cfg.env, es, splits.data, splits.split, paper_reference=paper,
                                   safety=safety is not None)
    for name, counts in extra.items():
        result["models"][name].update(counts)
    return add_fuel_models(result, trajs, resolve_fuel_models(cfg.get("fuel_models")), cfg.env)


def check_fuel_config(cfg: DictConfig) -> None:
    from .fuel_report import config_error

    if (err := config_error(cfg)) is not None:
        fail(err)


def run_evaluation(cfg: DictConfig) -> dict:
    checked(cfg)
    check_fuel_config(cfg)
    try:  # split=all: every event of the data, no split made (a file of one event works)
        splits = load_all(cfg.data) if cfg.split == "all" else build_splits(cfg.data)
        es = splits.get(cfg.split)
    except DataError as e:
        fail(str(e))
    print(f"[eco_torchrl] {splits.describe()}; evaluating on '{cfg.split}' ({len(es)} events)")
    # the human row is always there: every saving is relative to it (policy is checked by config.validate)
    baselines = {"all": ["human", "idm"], "human": ["human"], "idm": ["human", "idm"], "checkpoint": ["human", "idm"],
                 "mpc": ["human", "idm", "mpc"]}
    result = compare_models(cfg, splits, es, baselines[cfg.policy], cfg.checkpoint, subset=cfg.split)
    if cfg.checkpoint:
        result["checkpoint"] = str(cfg.checkpoint)
    path = write_outputs(run_dir(), result)
    print(markdown_table(result))
    print(f"[eco_torchrl] wrote {path} and table.md")
    return result


def make_logger(lcfg, out: Path, name: str, config: dict):
    from torchrl.record.loggers import get_logger

    if lcfg.backend == "none":
        return None
    if lcfg.backend == "csv":
        return get_logger("csv", logger_name=str(out / "logs"), experiment_name=name)
    if lcfg.backend == "wandb":
        import os

        os.environ.setdefault("WANDB_SILENT", "true")
        if lcfg.mode == "offline":
            os.environ["WANDB_MODE"] = "offline"
        return get_logger(
            "wandb", logger_name=str(out), experiment_name=name,
            wandb_kwargs={"offline": lcfg.mode == "offline", "mode": lcfg.mode, "project": lcfg.project,
                          "config": config, "log_env_packages": False},
        )
    fail(f"unknown logger.backend '{lcfg.backend}' (choose wandb, csv or none)")


def run_training(cfg: DictConfig) -> dict:
    import torch
    from omegaconf import OmegaConf

    from .checkpoint import TrainingError, load_checkpoint
    from .training import Trainer

    torch.set_flush_denormal(True)  # denormals slow CPU updates 5-7x (stack notes)
    checked(cfg)
    out = run_dir()
    resume = cfg.resume
    if resume:
        last = Path(resume) / "last.pt"
        if not last.is_file():
            fail(f"resume={resume}: no last.pt there (a run dir written by train.py is expected)")
        given = cli_overrides()
        ignored = [o for o in given if override_key(o).split(".")[0] not in ("resume", "episodes", "hydra")]
        if ignored:
            fail(f"resume: a resumed run keeps its own config; only episodes=N may be given with resume=, "
                 f"not {' '.join(ignored)}")
        try:
            saved = OmegaConf.create(load_checkpoint(last)["config"])
        except TrainingError as e:
            fail(str(e))
        if any(override_key(o) == "episodes" for o in given):
            saved.episodes = cfg.episodes  # the budget may be extended on resume; else the run's own
        cfg, out = checked(saved), Path(resume)
        print(f"[eco_torchrl] resuming {last} (its own config; episodes={cfg.episodes})")
    check_fuel_config(cfg)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    try:
        splits = build_splits(cfg.data)
    except DataError as e:
        fail(str(e))
    print(f"[eco_torchrl] {splits.describe()}")
    if not resume:
        (out / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    config = OmegaConf.to_container(cfg, resolve=True)
    logger = make_logger(cfg.logger, out, cfg.name, config)
    try:
        trainer = Trainer(cfg, splits, out, logger)
    except ValueError as e:
        fail(f"bad config: {e}")
    if resume:
        try:
            trainer.load(Path(resume) / "last.pt")
        except TrainingError as e:
            fail(str(e))
    try:
        P = trainer.train(progress_bar=cfg.logger.progress)
    except TrainingError as e:
        fail(str(e))
    except KeyboardInterrupt:
        trainer.save("last", with_buffer=True)
        trainer.write_curves()
        print(f"\n[eco_torchrl] interrupted at episode {trainer.progress.episodes}; resume with resume={out}")
        raise SystemExit(130)
    best = out / "best.pt"
    result = compare_models(cfg, splits, splits.test, ["human", "idm"], best if best.is_file() else out / "last.pt")
    result["training"] = {
        "algo": cfg.agent.algo, "seed": cfg.seed, "episodes": P.episodes, "frames": P.frames, "updates": P.updates,
        "train_collisions": P.collisions, "best_episode": P.best_episode, "selected_by": "validation",
        # validation score of best.pt (null before any validation): the objective of sweeps/optuna.yaml
        "best_val_score": P.best_score if P.best_episode >= 0 else None,
        "stopped_early": P.stopped_early,
        "n_train_events": len(splits.train), "n_val_events": len(splits.val),
        "validation": P.val_log,
    }
    write_outputs(out, result)
    # wall times go beside metrics.json, which stays identical for the same config and seed
    (out / "timing.json").write_text(json.dumps({k: round(v, 2) for k, v in trainer.timing.items()}, indent=1))
    if logger is not None:
        for k, v in result["models"]["ecofollower"].items():
            if isinstance(v, (int, float)):
                logger.log_scalar(f"test/{k}", float(v), step=P.frames)
    if logger is not None and hasattr(getattr(logger, "experiment", None), "finish"):
        logger.experiment.finish()  # close the wandb run (offline: ready for `wandb sync`)
    print(markdown_table(result))
    print(f"[eco_torchrl] run dir: {out} (metrics.json, table.md, training_curve.png, best.pt, last.pt)")
    return result
