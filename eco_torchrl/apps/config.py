"""The Hydra schema of every tool, its value checks, and the one conversion to typed settings.

Hydra checks every YAML file and command-line override against the dataclasses below, so an
unknown key or a wrong type fails before anything runs. ``validate(cfg)`` then checks the
*values*; every app and tool calls it first and turns a ``ConfigError`` into the one line
``error: <key>: <why>`` (exit code 2, ``apps.common.checked``). ``typed(cfg)`` then converts the
checked config once into its dataclasses (``params.py``), which is all the library below ever sees.

A number's or a flag's own constraint lives once, on its field's type (``params.py``:
``lr_actor: Positive``, ``gamma: Annotated[float, Interval(ge=0, lt=1)]``), and pydantic checks it
(``field_checks``). What is registered here with ``add_checks`` is what a field's type cannot say: a
choice among the allowed names, a list's items, and the rules across fields (a bound that names a
sibling key, one setting that needs another). Adding a group (e.g. ``mpc``), next to its dataclass::

    add_checks("mpc", *field_checks(MPCParams), one_of("solver", "osqp", "ipopt"),
               number("v_ref", le="v_max"))

A group (or a key) absent from the config is skipped, so train-only or optional groups need no
special case. A bound given as a string names a sibling key of the same group.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Callable, Optional

from annotated_types import Ge
from hydra import compose as _compose
from hydra import initialize_config_dir
from hydra.core.config_store import ConfigStore
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from ..params import (
    BUFFER_ACTIONS,
    CALIBRATE_METHODS,
    DEVICES,
    EVAL_POLICIES,
    EVAL_SPLITS,
    EXPORT_ACTORS,
    FALSIFY_METHODS,
    GAP_UPDATES,
    LOGGER_BACKENDS,
    LOGGER_MODES,
    LR_SCHEDULES,
    NOISES,
    OBS_NORM_ON,
    ORACLE_GAP_RULES,
    ORACLE_SOLVERS,
    SOURCES,
    SPLITS,
    STRESS_FAMILIES,
    STRESS_MODES,
    STRESS_POLICIES,
    SUITE_FAMILIES,
    SUMO_MODES,
    SUMO_STEP_METHODS,
    AgentConfig,
    CalibrateOptions,
    Count,
    DataConfig,
    EcoError,
    EnvConfig,
    FalsifyConfig,
    GeneralizationConfig,
    IDMParams,
    LoggerConfig,
    MixtureComponent,
    MPCParams,
    NonNegative,
    OracleParams,
    ParamError,
    PlatoonParams,
    SafetyParams,
    Seed,
    SumoOptions,
    ValStressConfig,
    field_tests,
    seed_in,
)
from ..physics.fuel_models import POWER_PREFIX, REWARD_FUEL_MODELS, FuelModelError, fuel_model
from ..physics.observation import check_obs
from ..physics.platoon import PatternError, parse_pattern
from ..physics.reward import RewardParams
from ..rl.algorithms import names as algorithm_names

CONF_DIR = str(Path(__file__).resolve().parents[2] / "conf")


@dataclass
class Simulation:
    """What every tool that drives followers shares: the reward, the simulator, the IDM baseline
    and the safety layer (the stress suite builds its own events on top of it)."""

    reward: RewardParams = field(default_factory=RewardParams)
    env: EnvConfig = field(default_factory=EnvConfig)
    idm: IDMParams = field(default_factory=IDMParams)
    safety: SafetyParams = field(default_factory=SafetyParams)
    platoon: PlatoonParams = field(default_factory=PlatoonParams)  # the cars behind the controlled one
    seed: Seed = 0


@dataclass
class _Common(Simulation):
    """What every app on recorded events shares: the events, and ``Simulation``."""

    data: DataConfig = field(default_factory=DataConfig)
    # fuel models of the test table's fuel columns (eco_torchrl/evaluation/fuel.py); null: vt_micro, plus
    # hbefa3, hbefa4, phemlight, phemlight5 when SUMO is installed (pip install -e '.[sumo]')
    fuel_models: Optional[list] = None


@dataclass
class TrainConfig(_Common):
    val_stress: ValStressConfig = field(default_factory=ValStressConfig)
    generalization: bool = True  # the generalization report after training (metrics.json, table.md)
    generalization_suite: GeneralizationConfig = field(default_factory=GeneralizationConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    episodes: Count = 3000
    eval_interval: Count = 250  # episodes between validation evaluations + checkpoints
    select_max_lag_pct: NonNegative = 1.0  # model selection: at most 1 % less distance than the validation humans
    resume: Optional[str] = None
    threads: Annotated[int, Ge(0)] = 0  # torch threads, 0 = torch default
    device: str = "cpu"  # cpu | cuda | auto: env, replay buffer, networks and losses (validation runs on the cpu)
    early_stop: Annotated[int, Ge(0)] = (
        0  # stop after this many validations without a better score (0: off, run the budget)
    )
    name: str = "ecofollower"


@dataclass
class EvalConfig(_Common):
    policy: str = "all"  # human | idm | all | checkpoint | mpc
    checkpoint: Optional[str] = None
    mpc: MPCParams = field(default_factory=MPCParams)
    split: str = "test"  # train | val | test | all (every event of the data, no split made)
    every: Count = 1  # keep events 0, k, 2k, ... of the split: a sample for a costly model (the string's oracle)
    oracle: Optional[str] = None  # an oracle run dir (python -m eco_torchrl.oracle): adds its row
    idm_extra: list = field(default_factory=list)  # more IDM rows 'idm:<name>' (conf/idm/<name>.yaml or a .yaml path)
    generalization: bool = False  # also the generalization report of the checkpoint (stress families, synthetic set)
    generalization_suite: GeneralizationConfig = field(default_factory=GeneralizationConfig)
    device: str = "cpu"  # cpu | cuda | auto: the checkpoint's policy and its env
    save_trajectories: bool = False  # also trajectories.npz: every row's (and its string's) raw trajectories


@dataclass
class OracleAppConfig(_Common):
    oracle: OracleParams = field(default_factory=OracleParams)
    split: str = "test"
    every: Count = 1  # keep events 0, k, 2k, ... of the split (evaluate.py every=k reads the same sample)
    threads: Annotated[int, Ge(0)] = 1


@dataclass
class SumoAppConfig(_Common):
    mode: str = "idm"  # idm | policy (also the first positional argument of the command)
    checkpoint: Optional[str] = None  # policy mode: a run dir (best.pt) or a .pt file
    split: str = "test"
    threads: Annotated[int, Ge(0)] = 1
    sumo: SumoOptions = field(default_factory=SumoOptions)


@dataclass
class StressConfig(Simulation):
    policy: str = "idm"  # idm | checkpoint (implied by checkpoint=)
    checkpoint: Optional[str] = None
    mode: str = "run"  # run | falsify
    n_per_family: Count = 1500
    families: list = field(default_factory=lambda: list(SUITE_FAMILIES))
    threads: Annotated[int, Ge(0)] = 1
    # a checkpoint's run also drives IDM (behind the same filter) over the same scenarios into <run dir>/idm and
    # writes the generalization block (the policy against IDM, per family) to stress.json and table.md
    generalization: bool = True
    compare: list = field(default_factory=list)  # more checkpoints in the generalization block, over the same scenarios
    falsify: FalsifyConfig = field(default_factory=FalsifyConfig)


@dataclass
class CalibrateConfig(_Common):
    calibrate: CalibrateOptions = field(default_factory=CalibrateOptions)


SCHEMAS = {
    "train_schema": TrainConfig,
    "eval_schema": EvalConfig,
    "oracle_schema": OracleAppConfig,
    "stress_schema": StressConfig,
    "sumo_schema": SumoAppConfig,
    "calibrate_schema": CalibrateConfig,
}


def register() -> None:
    """The one registration of every tool's schema (conf/<tool>.yaml names it in its defaults)."""
    cs = ConfigStore.instance()
    for name, node in SCHEMAS.items():
        cs.store(name=name, node=node)


register()


# ---------------------------------------------------------------- value checks
class ConfigError(EcoError, ValueError):
    """A config value that cannot run; ``str(e)`` is ``<key>: <why>``."""

    def __init__(self, key: str, why: str):
        super().__init__(f"{key}: {why}")
        self.key, self.why = key, why


@dataclass(frozen=True)
class Check:
    """One key of a group: ``test(value, group node, group path)`` returns why the value is bad, or
    None. A check with ``key=""`` gets the whole group node and may raise ``ConfigError`` itself."""

    key: str
    test: Callable[[Any, Any, str], Optional[str]]


# group path ("" = the top level) -> its checks, in order, each with the schema it is for (None: every one)
CHECKS: dict[str, list[tuple[Optional[type], Check]]] = {}


def add_checks(group: str, *checks: Check, schema: Optional[type] = None) -> None:
    """Register checks for ``group`` (a dotted path, "" for top-level keys); ``schema``: only for the
    configs of that tool (e.g. ``StressConfig``: its ``mode`` is not the SUMO tool's)."""
    CHECKS.setdefault(group, []).extend((schema, c) for c in checks)


def _full(group: str, key: str) -> str:
    return f"{group}.{key}" if group else key


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def number(
    key: str, gt=None, ge=None, lt=None, le=None, finite: bool = True, integer: bool = False, optional: bool = False
) -> Check:
    """A number with bounds; a bound may be a number or the name of a sibling key (a string)."""

    def test(v, node, group):
        if v is None:
            return None if optional else "must be set"
        if integer and not (isinstance(v, int) and not isinstance(v, bool)):
            return f"must be an integer, got {v!r}"
        if not _is_number(v):
            return f"must be a number, got {v!r}"
        if math.isnan(v) or (finite and math.isinf(v)):
            return f"must be a finite number, got {v}"
        for op, bound, ok in (
            (">", gt, lambda a, b: a > b),
            (">=", ge, lambda a, b: a >= b),
            ("<", lt, lambda a, b: a < b),
            ("<=", le, lambda a, b: a <= b),
        ):
            if bound is None:
                continue
            if isinstance(bound, str):
                b = node.get(bound) if bound in node else None
                if not _is_number(b):
                    continue  # the sibling's own check reports it
                what = f"{_full(group, bound)} ({b})"
            else:
                b, what = bound, f"{bound}"
            if not ok(v, b):
                lo, hi = (gt, "(") if gt is not None else (ge, "["), (lt, ")") if lt is not None else (le, "]")
                if _is_number(lo[0]) and _is_number(hi[0]):  # both bounds numbers: say the interval
                    return f"must be in {lo[1]}{lo[0]}, {hi[0]}{hi[1]}, got {v}"
                return f"must be {op} {what}, got {v}"
        return None

    return Check(key, test)


def one_of(key: str, *choices, optional: bool = False) -> Check:
    def test(v, node, group):
        if v is None and optional:
            return None
        if v not in choices:
            return f"must be one of {', '.join(map(str, choices))}; got {v!r}"
        return None

    return Check(key, test)


def flag(key: str) -> Check:
    return Check(key, lambda v, node, group: None if isinstance(v, bool) else f"must be true or false, got {v!r}")


def text(key: str, optional: bool = False) -> Check:
    def test(v, node, group):
        if v is None:
            return None if optional else "must be set"
        if not isinstance(v, str) or not v.strip():
            return f"must be a non-empty string, got {v!r}"
        return None

    return Check(key, test)


def int_list(key: str, ge: int = 1) -> Check:
    def test(v, node, group):
        items = list(v) if v is not None and not isinstance(v, str) else None
        if items is None or not all(isinstance(x, int) and not isinstance(x, bool) and x >= ge for x in items):
            return f"must be a list of integers >= {ge}, got {v!r}"
        return None

    return Check(key, test)


def rule(key: str, ok: Callable[[Any, Any], bool], why: str) -> Check:
    """A custom check: ``ok(value, group node)``; ``why`` is formatted with ``value``."""
    return Check(key, lambda v, node, group: None if ok(v, node) else why.format(value=v))


def field_checks(cls) -> list[Check]:
    """One check per number or flag field of the dataclass ``cls``, from its type and the constraints
    declared on it (``params.field_tests``: the one home of a field's own bounds, checked by pydantic).
    Fields of other types (choices, lists, text) keep their checks here."""
    return [Check(k, _value_test(t)) for k, t in field_tests(cls).items()]


def _value_test(test: Callable[[Any], Optional[str]]) -> Callable[[Any, Any, str], Optional[str]]:
    return lambda v, node, group: test(v)


def _idm_params(node, _node, group):
    try:
        IDMParams(**{k: node[k] for k in IDMParams.__dataclass_fields__ if k in node})
    except ParamError as e:  # the checks live with the model (params.IDMParams)
        raise ConfigError(_full(group, e.key), e.why) from None
    except TypeError as e:
        raise ConfigError(group, str(e)) from None
    return None


def _dataclass_check(cls, node, group):
    """The bounds that live with a dataclass (its ``check()``: ValueError ``[<group>.]<key>: <why>``)."""
    try:
        cls.from_cfg(node)
    except ValueError as e:
        key, _, why = str(e).removeprefix(f"{group}.").partition(": ")
        raise ConfigError(_full(group, key), why) from None
    return None


def _families(v):
    if isinstance(v, str) or not len(v) or not all(f in STRESS_FAMILIES for f in v):
        return f"must be a non-empty list of {list(STRESS_FAMILIES)}, got {v!r}"
    return None


def _data_split(v, node, group):
    if node.get("source") != "ngsim" and v != "random":
        return f"{v} needs the real data (data=ngsim); data.source={node.get('source')} only has split=random"
    return None


def _seed_range(use: str):
    """A check that the seed lies in ``params.SEED_RANGES[use]``."""

    def test(v, node, group):
        if not isinstance(v, int) or isinstance(v, bool):
            return None  # not an integer: the field's own check says so
        try:
            seed_in(use, v, "seed")
        except ValueError as e:
            return str(e).partition(": ")[2]
        return None

    return test


def _mixture(v, node, group):
    if isinstance(v, str) or not hasattr(v, "__len__"):
        return f"must be a list of components ({{kind: data|synthetic|stress, weight: ...}}), got {v!r}"
    for i, c in enumerate(v):
        try:
            known = MixtureComponent.__dataclass_fields__
            bad = [k for k in c.keys() if k not in known]
            if bad:
                return f"[{i}].{bad[0]}: not a setting of a component (choose {', '.join(known)})"
            MixtureComponent(**{k: c[k] for k in c.keys()}).check(f"[{i}]")
        except ValueError as e:
            return str(e)
    return None


def _obs(v, node, group):
    if isinstance(v, str) or not hasattr(v, "__len__"):
        return f"must be a list of features, got {v!r}"
    try:
        dflt = EnvConfig()
        check_obs(
            list(v),
            int(node.get("obs_past", 0)),
            float(node.get("preview_s", dflt.preview_s)),
            int(node.get("preview_points", dflt.preview_points)),
            float(node.get("dt", dflt.dt)),
        )
    except ValueError as e:
        key, _, why = str(e).removeprefix("env.").partition(": ")
        raise ConfigError(_full(group, key), why) from None
    return None


add_checks(
    "data",
    one_of("source", *SOURCES),
    one_of("split", *SPLITS),
    Check("split", _data_split),
    Check(
        "files",
        lambda v, n, g: (
            None
            if v is not None and not isinstance(v, str) and all(isinstance(f, str) and f for f in v)
            else f"must be a list of file paths, got {v!r}"
        ),
    ),
    rule(
        "files",
        lambda v, n: n.get("source") != "files" or len(v) > 0,
        "data.source=files needs data.files=[path, ...] (.npz, .npy or .mat)",
    ),
    text("dir", optional=True),
    *field_checks(DataConfig),
    Check("mixture", _mixture),
)
add_checks(
    "reward",
    *field_checks(RewardParams),
    rule(
        "w_far",
        lambda v, n: not v or math.isfinite(float(n.get("headway_max"))),
        "reward.w_far > 0 needs a finite reward.headway_max (the catch-up term measures the gap beyond it): with headway_max=.inf set reward.w_far=0",
    ),
)
add_checks(
    "env",
    *field_checks(EnvConfig),
    number("a_min", lt="a_max"),  # the bounds that name another field
    number("a_emergency", le="a_min"),
    number("fuel_a_min", lt="fuel_a_max"),
    one_of("gap_update", *GAP_UPDATES),
    Check("obs", _obs),
    rule(
        "preview_noise_corr_s",
        lambda v, n: not v or bool(n.get("preview_noise")),
        "env.preview_noise_corr_s={value} correlates the preview's forecast error: it needs env.preview_noise > 0",
    ),
)
add_checks("idm", *field_checks(IDMParams), Check("", _idm_params))


def _fuel_model_names(v, node, group):
    if v is None:
        return None
    if isinstance(v, str) or not all(isinstance(n, str) for n in v):
        return f"must be a list of fuel model names, got {v!r}"
    try:
        for n in v:
            fuel_model(n)
    except FuelModelError as e:
        return str(e)
    return None


def _reward_fuel_model(v, node, group):
    if isinstance(v, str) and v.startswith(
        POWER_PREFIX
    ):  # power:<vehicle>: its recorded human mean is checked at run time
        return None
    return (
        None
        if v in REWARD_FUEL_MODELS
        else f"must be one of {', '.join(REWARD_FUEL_MODELS)} or power:<vehicle>, got {v!r}"
    )


add_checks("reward", Check("fuel_model", _reward_fuel_model))
add_checks(
    "",
    Check("fuel_models", _fuel_model_names),
    Check(
        "idm_extra",
        lambda v, n, g: (
            None
            if not isinstance(v, str) and all(isinstance(x, str) and x for x in v)
            else f"must be a list of conf/idm names or .yaml paths, got {v!r}"
        ),
    ),
    Check(
        "oracle",
        lambda v, n, g: (
            None
            if v is None or (isinstance(v, str) and v) or hasattr(v, "keys")
            else f"must be an oracle run dir (python -m eco_torchrl.oracle), got {v!r}"
        ),
    ),
)


def _pattern(v, node, group):
    try:
        parse_pattern(v)
    except PatternError as e:
        return str(e)
    return None


add_checks("platoon", Check("pattern", _pattern), text("driver"), *field_checks(PlatoonParams))
add_checks("safety", *field_checks(SafetyParams), one_of("buffer_action", *BUFFER_ACTIONS))
add_checks(
    "mpc",
    text("name"),
    *field_checks(MPCParams),
    Check("", lambda node, _n, group: _dataclass_check(MPCParams, node, group)),
)  # types here, bounds with the controller (like idm)
add_checks(
    "agent",
    *field_checks(AgentConfig),
    number("buffer_size", ge="batch_size", integer=True),  # the bounds that name another field
    number("sigma_end", le="sigma_init"),
    int_list("actor_hidden"),
    int_list("critic_hidden"),
    one_of("noise", *NOISES),
    one_of("obs_norm_on", *OBS_NORM_ON),
    one_of("algo", *algorithm_names()),
    one_of("lr_schedule", *LR_SCHEDULES),
    one_of("export_actor", *EXPORT_ACTORS),
    text("demo_oracle", optional=True),
    rule(
        "bc_pretrain_steps",
        lambda v, n: not v or bool(n.get("demo_oracle")),
        "agent.bc_pretrain_steps > 0 needs agent.demo_oracle=<an oracle run dir of the training events>",
    ),
    rule(
        "bc_weight",
        lambda v, n: not v or bool(n.get("demo_oracle")),
        "agent.bc_weight > 0 needs agent.demo_oracle=<an oracle run dir of the training events>",
    ),
    rule(
        "demo_fraction",
        lambda v, n: not v or bool(n.get("demo_oracle")),
        "agent.demo_fraction > 0 needs agent.demo_oracle=<an oracle run dir of the training events>",
    ),
)


add_checks(
    "val_stress",
    *field_checks(ValStressConfig),
    Check("seed", _seed_range("validation")),
    Check("families", lambda v, n, g: _families(v)),
)
add_checks(
    "logger",
    one_of("backend", *LOGGER_BACKENDS),
    text("project"),
    text("group", optional=True),
    one_of("mode", *LOGGER_MODES),
    *field_checks(LoggerConfig),
)
add_checks(
    "",
    text("resume", optional=True),
    text("name"),
    one_of("split", *EVAL_SPLITS),
    text("checkpoint", optional=True),
    one_of("device", *DEVICES),
)
for _schema in SCHEMAS.values():  # each tool's own top-level numbers and flags, before its other rules
    add_checks("", *field_checks(_schema), schema=_schema)
add_checks(
    "",
    one_of("policy", *EVAL_POLICIES),
    rule(
        "policy",
        lambda v, n: v != "checkpoint" or bool(n.get("checkpoint")),
        "policy=checkpoint needs checkpoint=<run dir or .pt file>",
    ),
    schema=EvalConfig,
)
# the oracle (its own bounds live with its dataclass, like idm's and mpc's)
add_checks(
    "oracle",
    *field_checks(OracleParams),
    one_of("gap_rule", *ORACLE_GAP_RULES),
    one_of("solver", *ORACLE_SOLVERS),
    Check(
        "objective",
        lambda v, n, g: (
            None
            if v == "vt_micro" or (isinstance(v, str) and v.startswith(POWER_PREFIX))
            else f"must be vt_micro or power:<vehicle>, got {v!r}"
        ),
    ),
    Check("", lambda node, _n, group: _dataclass_check(OracleParams, node, group)),
    schema=OracleAppConfig,
)
add_checks(
    "",
    rule(
        "env",
        lambda v, n: not float(v.a_max) > float(v.fuel_a_max),
        "the oracle needs env.a_max <= env.fuel_a_max (VT-Micro's validity range)",
    ),
    schema=OracleAppConfig,
)
# the stress suite
add_checks(
    "",
    one_of("policy", *STRESS_POLICIES),
    one_of("mode", *STRESS_MODES),
    Check("families", lambda v, n, g: _families(v)),
    Check("seed", _seed_range("evaluation")),
    Check(
        "compare",
        lambda v, n, g: (
            None
            if not isinstance(v, str) and all(isinstance(x, str) and x for x in v)
            else f"must be a list of run dirs or .pt files, got {v!r}"
        ),
    ),
    rule(
        "compare",
        lambda v, n: not v or n.get("policy") == "checkpoint" or bool(n.get("checkpoint")),
        "compare=[...] needs checkpoint=<run dir> (the first policy of the comparison)",
    ),
    rule(
        "checkpoint",
        lambda v, n: n.get("policy") != "checkpoint" or bool(v),
        "policy=checkpoint needs checkpoint=<run dir or .pt file>",
    ),
    schema=StressConfig,
)
add_checks(
    "generalization_suite",
    *field_checks(GeneralizationConfig),
    Check("seed", _seed_range("evaluation")),
    Check("families", lambda v, n, g: _families(v)),
    Check("energy_models", _fuel_model_names),
    one_of("oracle_solver", *ORACLE_SOLVERS),
)
add_checks(
    "falsify",
    one_of("method", *FALSIFY_METHODS),
    *field_checks(FalsifyConfig),
    Check("families", lambda v, n, g: _families(v)),
    schema=StressConfig,
)
# the SUMO co-simulation
add_checks(
    "",
    one_of("mode", *SUMO_MODES),
    rule(
        "checkpoint",
        lambda v, n: n.get("mode") != "policy" or bool(v),
        "policy mode needs checkpoint=<run dir or .pt file>",
    ),
    schema=SumoAppConfig,
)
add_checks(
    "sumo",
    one_of("step_method", *SUMO_STEP_METHODS, "both"),
    *field_checks(SumoOptions),
    schema=SumoAppConfig,
)
# the IDM calibration
add_checks(
    "calibrate",
    one_of("method", *CALIBRATE_METHODS),
    *field_checks(CalibrateOptions),
    text("out", optional=True),
    Check(
        "bounds",
        lambda v, n, g: None if hasattr(v, "keys") else f"must be a mapping of [lo, hi] per parameter, got {v!r}",
    ),
    Check("", lambda node, _n, group: _dataclass_check(CalibrateOptions, node, group)),
    schema=CalibrateConfig,
)


def validate(cfg) -> None:
    """Check every registered key that ``cfg`` holds; raise ``ConfigError`` on the first bad one."""
    schema = OmegaConf.get_type(cfg)  # the tool's dataclass (a plain dict for a config read back from a file)
    for group, checks in CHECKS.items():
        node = cfg if not group else OmegaConf.select(cfg, group, default=None)
        if node is None:
            continue
        for for_schema, c in checks:
            if for_schema is not None and schema is not for_schema and schema in SCHEMAS.values():
                continue
            try:
                if not c.key:
                    c.test(node, node, group)
                    continue
                if c.key not in node:
                    continue
                why = c.test(node[c.key], node, group)
            except OmegaConfBaseException as e:  # e.g. a missing value (???) or a failed interpolation
                raise ConfigError(_full(group, c.key) if c.key else group, str(e).splitlines()[0]) from None
            if why:
                raise ConfigError(_full(group, c.key), why)


def compose(config_name: str = "evaluate", overrides: list[str] | None = None):
    """Compose a config from ``conf/`` outside a Hydra app (module CLIs, tests)."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return _compose(config_name=config_name, overrides=list(overrides or []))
