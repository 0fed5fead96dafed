"""Structured (typed) configs. Hydra validates every YAML file and command-line override
against these dataclasses, so an unknown key or a wrong type fails before anything runs."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from hydra.core.config_store import ConfigStore

from .env.reward import RewardParams as RewardConfig
from .physics.idm import IDMParams as IDMConfig
from .physics.safety import SafetyParams as SafetyConfig

CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")


@dataclass
class DataConfig:
    source: str = "synthetic"  # synthetic | ngsim | files
    dir: Optional[str] = None  # ngsim only; default ${oc.env:ECO_TORCHRL_DATA,...}
    files: list = field(default_factory=list)  # files only: .npy (object array of (T,4)) or .mat paths
    split: str = "random"  # paper | random
    train_ratio: float = 0.7
    split_seed: int = 0
    val_fraction: float = 0.1  # of the training events, for model selection
    min_length: int = 20  # steps; shorter events are an error
    n_events: int = 600  # synthetic only
    synthetic_seed: int = 0  # synthetic only


@dataclass
class EnvConfig:
    dt: float = 0.1
    a_min: float = -2.0  # m/s^2, action bound (Zhu et al. 2020 code)
    a_max: float = 2.0
    a_emergency: float = -8.0  # m/s^2, full braking, only behind the safety filter (conf/env/default.yaml)
    v_min: float = 0.01  # m/s, speed floor
    gap_update: str = "trapezoid"  # trapezoid (paper) | forward (the data files' convention)
    fuel_a_min: float = -1.5  # m/s^2, VT-Micro validity clip
    fuel_a_max: float = 3.0
    num_envs: int = 64  # training batch of events
    eval_batch: int = 1024  # evaluation batch (walks every event once)


@dataclass
class AgentConfig:
    actor_hidden: list = field(default_factory=lambda: [64, 64])
    critic_hidden: list = field(default_factory=lambda: [64, 64])
    lr_actor: float = 1e-4
    lr_critic: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005
    batch_size: int = 256
    buffer_size: int = 200_000
    frames_per_batch: int = 640
    updates_per_batch: int = 32
    warmup_frames: int = 5_120
    noise: str = "ou"  # ou | gaussian
    sigma_init: float = 0.6
    sigma_end: float = 0.05
    anneal_frac: float = 0.6  # of the frame budget
    obs_norm: bool = True
    grad_clip: float = 10.0


@dataclass
class LoggerConfig:
    backend: str = "wandb"  # wandb | csv | none
    project: str = "eco_torchrl"
    mode: str = "offline"
    progress: bool = True


@dataclass
class _Common:
    """What every app shares: the events, the reward, the simulator and the IDM baseline."""

    data: DataConfig = field(default_factory=DataConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    idm: IDMConfig = field(default_factory=IDMConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    seed: int = 0


@dataclass
class TrainConfig(_Common):
    agent: AgentConfig = field(default_factory=AgentConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    episodes: int = 3000
    eval_interval: int = 250  # episodes between validation evaluations + checkpoints
    select_max_lag_pct: float = 1.0  # model selection: at most 1 % less distance than the validation humans
    resume: Optional[str] = None
    threads: int = 0  # torch threads, 0 = torch default
    name: str = "ecofollower"


@dataclass
class EvalConfig(_Common):
    policy: str = "all"  # human | idm | all | checkpoint
    checkpoint: Optional[str] = None
    split: str = "test"
    idm_extra: list = field(default_factory=list)  # more IDM rows 'idm:<name>' (conf/idm/<name>.yaml or a .yaml path)


def register() -> None:
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(name="eval_schema", node=EvalConfig)


register()


def compose(config_name: str = "evaluate", overrides: list[str] | None = None):
    """Compose a config from ``conf/`` outside a Hydra app (module CLIs, tests)."""
    from hydra import compose as _compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return _compose(config_name=config_name, overrides=list(overrides or []))
