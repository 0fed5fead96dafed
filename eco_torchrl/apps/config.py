"""The Hydra schema of every tool and its one validation, the whole config at once.

Hydra composes a tool's config against its dataclass below (an unknown key or a wrong type fails
before anything runs); ``load(cfg)`` then validates it as a whole through pydantic and returns the
typed settings (``params.py``), which is all the library below ever sees. Each field's constraint lives
on its type (``lr_actor: Positive``, ``noise: choice("ou", "gaussian")``), each rule across fields in its class's
``rules(at)`` method; the first failure is a ``ConfigError`` ``<key>: <why>``, which the apps print as
one line ``error: <key>: <why>`` with exit code 2 (``apps.common``). Adding a group is adding its
dataclass to a schema; nothing here names its keys.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import functools
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, List, Optional

from annotated_types import Ge
from hydra import compose as _compose
from hydra import initialize_config_dir
from hydra.core.config_store import ConfigStore
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException
from pydantic import TypeAdapter
from pydantic_core import SchemaValidator, ValidationError

from ..control.calibration import CalibrateOptions
from ..control.oracle.problem import OracleParams
from ..params import (
    EVAL_SPLITS,
    STRESS_FAMILIES,
    SUITE_FAMILIES,
    AgentConfig,
    ConfigError,
    Count,
    DataConfig,
    EnvConfig,
    FalsifyConfig,
    GeneralizationConfig,
    IDMParams,
    LoggerConfig,
    MPCParams,
    NonNegative,
    PlatoonParams,
    SafetyParams,
    Seed,
    SumoOptions,
    Text,
    ValStressConfig,
    choice,
    field_types,
    names_of,
    seeds,
)
from ..physics.fuel_models import FuelModelError, fuel_model
from ..physics.observation import check_obs
from ..physics.platoon import PatternError, parse_pattern
from ..physics.reward import RewardParams
from ..rl.algorithms import names as algorithm_names

CONF_DIR = str(Path(__file__).resolve().parents[2] / "conf")


_NEEDS_CHECKPOINT = "needs checkpoint=<run dir or .pt file>"


def _needs(key: str, ok: bool, why: str) -> None:
    if not ok:
        raise ConfigError(key, why)


@dataclass
class Simulation:
    """What every tool that drives followers shares: the reward, the simulator, the IDM baseline
    and the safety layer (the stress suite builds its own events on top of it)."""

    reward: RewardParams = field(default_factory=RewardParams)
    env: EnvConfig = field(default_factory=EnvConfig)
    idm: IDMParams = field(default_factory=IDMParams)
    safety: SafetyParams = field(default_factory=SafetyParams)
    platoon: PlatoonParams = field(default_factory=PlatoonParams)  # the cars behind the controlled one
    seed: Seed = 0  # the run's seed: networks, exploration, event draws

    def rules(self, at: str) -> None:
        """What the physics' own registries check: the observation and the string's pattern."""
        e = self.env
        try:
            check_obs(list(e.obs), e.obs_past, e.preview_s, e.preview_points, e.dt)
        except ValueError as err:
            key, _, why = str(err).removeprefix("env.").partition(": ")
            raise ConfigError(f"env.{key}", why) from None
        try:
            parse_pattern(self.platoon.pattern)
        except PatternError as err:
            raise ConfigError("platoon.pattern", str(err)) from None


@dataclass
class _Common(Simulation):
    """What every app on recorded events shares: the events, and ``Simulation``."""

    data: DataConfig = field(default_factory=DataConfig)
    # fuel models of the test table's fuel columns (eco_torchrl/evaluation/fuel.py); null: vt_micro, plus
    # hbefa3, hbefa4, phemlight, phemlight5 when SUMO is installed (pip install -e '.[sumo]')
    fuel_models: Optional[List[Text]] = None

    def rules(self, at: str) -> None:
        super().rules(at)
        suite = getattr(self, "generalization_suite", None)
        for key, names in (
            ("fuel_models", self.fuel_models),
            ("generalization_suite.energy_models", suite and suite.energy_models),
        ):
            try:
                [fuel_model(n) for n in names or ()]
            except FuelModelError as err:
                raise ConfigError(key, str(err)) from None


@dataclass
class TrainConfig(_Common):
    val_stress: ValStressConfig = field(default_factory=ValStressConfig)
    generalization: bool = True  # the generalization report after training (metrics.json, table.md)
    generalization_suite: GeneralizationConfig = field(default_factory=GeneralizationConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    episodes: Count = 3000  # the frame budget, in episodes of the training events
    eval_interval: Count = 250  # episodes between validation evaluations + checkpoints
    select_max_lag_pct: NonNegative = 1.0  # model selection: at most 1 % less distance than the validation humans
    resume: Optional[Text] = None  # a run dir whose last.pt the run continues (its own config kept)
    threads: Annotated[int, Ge(0)] = 0  # torch threads, 0 = torch default
    # cpu | cuda | auto: env, replay buffer, networks and losses (validation runs on the cpu)
    device: choice("cpu", "cuda", "auto") = "cpu"
    # stop after this many validations without a better score (0: off, run the budget)
    early_stop: Annotated[int, Ge(0)] = 0
    name: Text = "ecofollower"  # the policy's row name in metrics.json and table.md

    def rules(self, at: str) -> None:
        super().rules(at)
        names = algorithm_names()  # the registry's (rl/algorithms/)
        _needs("agent.algo", self.agent.algo in names, f"must be one of {', '.join(names)}, got {self.agent.algo!r}")


@dataclass
class EvalConfig(_Common):
    # the rows: human, idm, all (both), a checkpoint's, the MPC's
    policy: choice("human", "idm", "all", "checkpoint", "mpc") = "all"
    checkpoint: Optional[Text] = None  # a run dir (best.pt) or a .pt file; pretrained: the shipped policy
    mpc: MPCParams = field(default_factory=MPCParams)
    split: choice(*EVAL_SPLITS) = "test"  # all: every event of the data, no split made
    every: Count = 1  # keep events 0, k, 2k, ... of the split: a sample for a costly model (the string's oracle)
    oracle: Optional[Text] = None  # an oracle run dir (python -m eco_torchrl.oracle): adds its row
    # more IDM rows 'idm:<name>' (conf/idm/<name>.yaml or a .yaml path)
    idm_extra: List[Text] = field(default_factory=list)
    generalization: bool = False  # also the generalization report of the checkpoint (stress families, synthetic set)
    generalization_suite: GeneralizationConfig = field(default_factory=GeneralizationConfig)
    device: choice("cpu", "cuda", "auto") = "cpu"  # the checkpoint's policy and its env
    save_trajectories: bool = False  # also trajectories.npz: every row's (and its string's) raw trajectories

    def rules(self, at: str) -> None:
        super().rules(at)
        _needs("policy", self.policy != "checkpoint" or bool(self.checkpoint), f"=checkpoint {_NEEDS_CHECKPOINT}")


@dataclass
class OracleAppConfig(_Common):
    oracle: OracleParams = field(default_factory=OracleParams)
    split: choice(*EVAL_SPLITS) = "test"  # the events solved
    every: Count = 1  # keep events 0, k, 2k, ... of the split (evaluate.py every=k reads the same sample)
    threads: Annotated[int, Ge(0)] = 1  # torch threads

    def rules(self, at: str) -> None:
        super().rules(at)
        ok = self.env.a_max <= self.env.fuel_a_max
        _needs("env.a_max", ok, "the oracle needs env.a_max <= env.fuel_a_max (VT-Micro's validity range)")


@dataclass
class SumoAppConfig(_Common):
    mode: choice("idm", "policy") = "idm"  # also the first positional argument of the command
    checkpoint: Optional[Text] = None  # policy mode: a run dir (best.pt) or a .pt file
    split: choice(*EVAL_SPLITS) = "test"  # the events driven
    threads: Annotated[int, Ge(0)] = 1  # torch threads
    sumo: SumoOptions = field(default_factory=SumoOptions)

    def rules(self, at: str) -> None:
        super().rules(at)
        _needs("checkpoint", self.mode != "policy" or bool(self.checkpoint), f"mode=policy {_NEEDS_CHECKPOINT}")


@dataclass
class StressConfig(Simulation):
    policy: choice("idm", "checkpoint") = "idm"  # implied by checkpoint=
    checkpoint: Optional[Text] = None  # a run dir (best.pt) or a .pt file: its policy driven
    mode: choice("run", "falsify") = "run"  # the suite's scenarios, or a CMA-ES search for the worst ones
    n_per_family: Count = 1500  # scenarios per family
    families: names_of(STRESS_FAMILIES) = field(default_factory=lambda: list(SUITE_FAMILIES))  # the families driven
    threads: Annotated[int, Ge(0)] = 1  # torch threads
    # a checkpoint's run also drives IDM (behind the same filter) over the same scenarios into <run dir>/idm and
    # writes the generalization block (the policy against IDM, per family) to stress.json and table.md
    generalization: bool = True
    # more checkpoints in the generalization block, over the same scenarios
    compare: List[Text] = field(default_factory=list)
    falsify: FalsifyConfig = field(default_factory=FalsifyConfig)
    seed: seeds("evaluation") = 0  # the scenarios' seed (an evaluation seed; a validation seed compares variants)

    def rules(self, at: str) -> None:
        super().rules(at)
        _needs(
            "checkpoint", self.policy != "checkpoint" or bool(self.checkpoint), f"policy=checkpoint {_NEEDS_CHECKPOINT}"
        )
        _needs(
            "compare",
            not self.compare or bool(self.checkpoint),
            "needs checkpoint=<run dir> (the first policy compared)",
        )


@dataclass
class CalibrateConfig(_Common):
    calibrate: CalibrateOptions = field(default_factory=CalibrateOptions)


# the schema of each tool, by the name of its config file (conf/<name>.yaml names it as <name>_schema)
SCHEMAS = {
    "config": TrainConfig,
    "evaluate": EvalConfig,
    "oracle": OracleAppConfig,
    "stress": StressConfig,
    "sumo": SumoAppConfig,
    "calibrate": CalibrateConfig,
}
_STORED = {"config": "train_schema", "evaluate": "eval_schema"}


def register() -> None:
    """The one registration of every tool's schema (conf/<tool>.yaml names it in its defaults)."""
    cs = ConfigStore.instance()
    for name, node in SCHEMAS.items():
        cs.store(name=_STORED.get(name, f"{name}_schema"), node=node)


register()


# ---------------------------------------------------------------- the one validation
def _policy(s):
    """The config's policy on pydantic's schema, set in one place: scalars strict (no float for an integer,
    no number for a flag, no string for a number), floats finite unless their field says ``MAY_BE_INF``,
    unknown keys refused; a group given as a mapping."""
    if isinstance(s, list):
        for x in s:
            _policy(x)
    if not isinstance(s, dict):
        return
    kind = s.get("type")
    if kind in ("int", "float", "bool", "str", "list", "dict"):
        s["strict"] = True
    if kind == "float":
        s.setdefault("allow_inf_nan", False)
    if kind == "dataclass-args":
        s["extra_behavior"] = "forbid"
    for v in s.values():
        _policy(v)


@functools.cache
def _validator(schema: type):
    core = copy.deepcopy(TypeAdapter(schema).core_schema)
    _policy(core)
    return SchemaValidator(core)


_SAYS = {  # pydantic's error types, as what the value must be
    "greater_than": "> {gt}",
    "greater_than_equal": ">= {ge}",
    "less_than": "< {lt}",
    "less_than_equal": "<= {le}",
    "int_type": "an integer",
    "int_from_float": "an integer",
    "float_type": "a number",
    "finite_number": "a finite number",
    "bool_type": "true or false",
    "string_type": "a string",
    "list_type": "a list",
    "dict_type": "a mapping",
    "dataclass_type": "a mapping (a group of settings)",
    "too_short": "non-empty",
}


def _key(loc) -> str:
    return "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in loc).lstrip(".")


def _error(err: dict, schema: type) -> ConfigError:
    """pydantic's error as ``<key>: <why>``."""
    kind, got, key = err["type"], err.get("input"), _key(err["loc"])
    if kind == "missing":
        return ConfigError(key, "must be set")
    if kind in ("extra_forbidden", "unexpected_keyword_argument"):
        return ConfigError(key, no_such_key(key, keys_at(schema, key.rpartition(".")[0])))
    if kind == "check":
        return ConfigError(key, err["msg"])
    says = _SAYS.get(kind)
    ctx = {k: int(v) if isinstance(v, float) and v.is_integer() else v for k, v in err.get("ctx", {}).items()}
    why = f"must be {says.format(**ctx)}" if says else err["msg"]
    return ConfigError(key, f"{why}, got {got!r}")


def _rules(obj, at: str = "") -> None:
    """Each dataclass's cross-field ``rules(at)``, the groups' before the tool's own."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        for i, x in enumerate(v if isinstance(v, list) else [v]):
            if dataclasses.is_dataclass(x):
                _rules(x, f"{at}{f.name}{f'[{i}]' if isinstance(v, list) else ''}.")
    if hasattr(obj, "rules"):
        obj.rules(at)


def load(cfg, schema: type | None = None):
    """The config ``cfg`` (a composed DictConfig, or plain data read back from a file with its tool's
    ``schema``) validated as a whole and converted to its dataclasses; ``ConfigError`` on the first bad key."""
    schema = schema or OmegaConf.get_type(cfg)
    if not dataclasses.is_dataclass(schema):
        raise ConfigError("config", f"no schema to validate it against (a tool's: {', '.join(SCHEMAS)})")
    try:
        data = OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True) if OmegaConf.is_config(cfg) else cfg
        obj = _validator(schema).validate_python(data)
    except OmegaConfBaseException as e:  # a missing value (???) or a failed interpolation
        raise ConfigError(getattr(e, "full_key", None) or "config", str(e).splitlines()[0]) from None
    except ValidationError as e:
        raise _error(e.errors()[0], schema) from None
    _rules(obj)
    return obj


validate = load


def keys_at(schema: type, path: str) -> list[str]:
    """The keys of the group at the dotted ``path`` of ``schema`` (its fields), [] where there is none."""
    cls = schema
    for part in filter(None, path.split(".")):
        t = field_types(cls).get(part) if dataclasses.is_dataclass(cls) else None
        args = [t, *typing.get_args(t)] if t is not None else []
        cls = next((a for a in args if dataclasses.is_dataclass(a)), None)
        if cls is None:
            return []
    return [f.name for f in dataclasses.fields(cls)]


def no_such_key(key: str, names) -> str:
    """Why ``key`` is refused: no such key, and the nearest of ``names`` (its group's keys)."""
    group, _, name = key.rpartition(".")
    near = difflib.get_close_matches(name, list(names), n=1)
    return "no such key" + (f" (did you mean {group + '.' if group else ''}{near[0]}?)" if near else "")


def compose(config_name: str = "evaluate", overrides: list[str] | None = None, hydra: bool = False, config_dir=None):
    """Compose a config from ``conf/`` outside a Hydra app (module CLIs, tests); ``hydra``: with its
    ``hydra`` node (a multirun's sweeper); ``config_dir``: a directory of configs over conf/ (``--config-dir``)."""
    GlobalHydra.instance().clear()
    extra = [f"hydra.searchpath=[file://{CONF_DIR}]"] if config_dir else []
    with initialize_config_dir(config_dir=str(Path(config_dir or CONF_DIR).resolve()), version_base="1.3"):
        return _compose(config_name=config_name, overrides=extra + list(overrides or []), return_hydra_config=hydra)
