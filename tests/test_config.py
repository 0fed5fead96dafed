"""Config value checks (eco_torchrl.config.validate): one place, one line `error: <key>: <why>`, exit 2."""

import copy
import functools
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from conftest import ROOT, run_app
from omegaconf import OmegaConf

from eco_torchrl.apps.config import CHECKS, ConfigError, add_checks, compose, number, one_of, validate


@pytest.mark.parametrize(
    "name,overrides",
    [
        ("evaluate", []),
        ("config", []),
        ("evaluate", ["data=ngsim"]),
        ("evaluate", ["data=files", "data.files=[a.npz]"]),
        ("evaluate", ["reward=paper", "safety=none", "split=all"]),
        ("config", ["logger=csv"]),
        ("config", ["logger=none"]),
        ("evaluate", ["policy=checkpoint", "checkpoint=outputs/x"]),
        ("evaluate", ["env.gap_update=forward"]),
    ],
)
def test_shipped_configs_are_valid(name, overrides):
    validate(compose(name, overrides))


BAD = [  # (config, override, key in the message, part of the reason)
    ("config", "logger.group=' '", "logger.group", "non-empty string"),
    ("config", "agent.algo=ppo", "agent.algo", "crossq"),
    ("config", "agent.quantiles=0", "agent.quantiles", ">= 1"),
    ("config", "agent.renorm_momentum=0", "agent.renorm_momentum", "(0, 1]"),
    ("evaluate", "env.dt=0", "env.dt", "> 0"),
    ("evaluate", "env.dt=inf", "env.dt", "finite"),
    ("evaluate", "env.dt=nan", "env.dt", "finite"),
    ("evaluate", "reward.headway_sigma=-1", "reward.headway_sigma", "> 0"),
    ("evaluate", "reward.w_fuel=-1", "reward.w_fuel", ">= 0"),
    ("evaluate", "reward.headway_max=0", "reward.headway_max", "> 0"),
    ("evaluate", "data.train_ratio=1.5", "data.train_ratio", "got 1.5"),
    ("evaluate", "data.train_ratio=0", "data.train_ratio", "in (0, 1), got 0"),
    ("evaluate", "data.val_fraction=1", "data.val_fraction", "in (0, 1), got 1"),
    ("evaluate", "data.source=csv", "data.source", "synthetic, ngsim, files"),
    ("evaluate", "data.split=paper", "data.split", "needs the real data"),
    ("evaluate", "data.min_length=1", "data.min_length", ">= 2"),
    ("evaluate", "data.source=files", "data.files", "needs data.files"),
    ("evaluate", "data.n_events=0", "data.n_events", ">= 1"),
    ("evaluate", "data.split_seed=-1", "data.split_seed", "in [0, 4294967295], got -1"),
    ("evaluate", "env.a_min=3", "env.a_min", "< env.a_max (2.0)"),
    ("evaluate", "env.a_emergency=-1", "env.a_emergency", "<= env.a_min (-2.0)"),
    ("evaluate", "env.v_min=-0.1", "env.v_min", ">= 0"),
    ("evaluate", "env.fuel_a_min=4", "env.fuel_a_min", "< env.fuel_a_max (3.0)"),
    ("evaluate", "env.gap_update=euler", "env.gap_update", "trapezoid, forward"),
    ("evaluate", "env.num_envs=0", "env.num_envs", ">= 1"),
    ("evaluate", "env.eval_batch=0", "env.eval_batch", ">= 1"),
    ("evaluate", "idm.T=0", "idm.T", "must be > 0"),
    ("evaluate", "idm.s0=-1", "idm.s0", "must be >= 0"),
    ("evaluate", "safety.leader_decel=0", "safety.leader_decel", "> 0"),
    ("evaluate", "safety.reaction_time=-0.1", "safety.reaction_time", ">= 0"),
    ("evaluate", "safety.standstill_gap=-1", "safety.standstill_gap", ">= 0"),
    ("evaluate", "safety.buffer_action=both", "safety.buffer_action", "applied, policy"),
    ("evaluate", "safety.penalty=-1", "safety.penalty", ">= 0"),
    ("evaluate", "split=everything", "split", "train, val, test, all"),
    ("evaluate", "policy=lqr", "policy", "human, idm, all, checkpoint"),
    ("evaluate", "policy=checkpoint", "policy", "needs checkpoint="),
    ("evaluate", "seed=-1", "seed", "in [0, 4294967295], got -1"),
    ("config", "episodes=0", "episodes", ">= 1"),
    ("config", "eval_interval=0", "eval_interval", ">= 1"),
    ("config", "threads=-1", "threads", ">= 0"),
    ("config", "select_max_lag_pct=-1", "select_max_lag_pct", ">= 0"),
    ("config", "agent.batch_size=0", "agent.batch_size", ">= 1"),
    ("config", "agent.buffer_size=100", "agent.buffer_size", ">= agent.batch_size (256)"),
    ("config", "agent.gamma=1", "agent.gamma", "in [0, 1), got 1"),
    ("config", "agent.tau=0", "agent.tau", "in (0, 1], got 0"),
    ("config", "agent.lr_actor=0", "agent.lr_actor", "> 0"),
    ("config", "agent.noise=brown", "agent.noise", "ou, gaussian"),
    ("config", "agent.sigma_end=2", "agent.sigma_end", "<= agent.sigma_init (1.096)"),
    ("config", "agent.anneal_frac=2", "agent.anneal_frac", "in [0, 1], got 2"),
    ("config", "agent.updates_per_batch=0", "agent.updates_per_batch", ">= 1"),
    ("config", "agent.actor_hidden=[64,0]", "agent.actor_hidden", "integers >= 1"),
    ("config", "logger.backend=tensorboard", "logger.backend", "wandb, csv, none"),
    ("config", "logger.mode=sometimes", "logger.mode", "offline"),
    ("config", "name=''", "name", "non-empty"),
    ("config", "env.preview_noise_corr_s=2", "env.preview_noise_corr_s", "needs env.preview_noise > 0"),
]


@functools.cache
def _base(name):
    return compose(name)


def _with(name, override):
    """``compose(name, [override])``, faster: the override set on a copy of the composed (typed) config."""
    k, v = override.split("=", 1)
    cfg = copy.deepcopy(_base(name))
    OmegaConf.update(cfg, k, yaml.safe_load(v), merge=False)
    return cfg


@pytest.mark.parametrize("name,override,key,why", BAD, ids=[b[1] for b in BAD])
def test_bad_value_names_its_key(name, override, key, why):
    with pytest.raises(ConfigError) as e:
        validate(_with(name, override))
    assert e.value.key == key and why in e.value.why, str(e.value)
    assert str(e.value).startswith(f"{key}: ") and "\n" not in str(e.value)


TOOLS = ("config", "evaluate", "oracle", "stress", "sumo", "calibrate")  # conf/<tool>.yaml: every tool's schema


def _groups(node, path=""):
    """(group path, its node) of ``node`` and of every group below it."""
    yield path, node
    for k in node:
        if OmegaConf.is_dict(node[k]) and k != "hydra" and not (path == "calibrate" and k == "bounds"):
            yield from _groups(node[k], f"{path}.{k}" if path else k)


@pytest.mark.parametrize("name", TOOLS)
def test_every_schema_key_of_every_tool_has_a_check(name):
    """A key of a shipped config without a check (for that tool's schema) would go unvalidated."""
    cfg = compose(name)
    schema = OmegaConf.get_type(cfg)
    for group, node in _groups(cfg):
        checked = {c.key for s, c in CHECKS.get(group, []) if s is None or s is schema}
        keys = {k for k in node if not OmegaConf.is_dict(node[k]) or (group == "calibrate" and k == "bounds")}
        assert keys <= checked, (name, group, keys - checked)


def test_new_groups_register_checks_and_absent_groups_are_skipped():
    try:
        add_checks(
            "mpc_test",
            number("horizon", gt=0, integer=True),
            one_of("solver", "osqp", "ipopt"),
            number("q_min", le="q_max"),
        )
        validate(OmegaConf.create({"seed": 0}))  # group absent: skipped
        validate(OmegaConf.create({"mpc_test": {"horizon": 10, "solver": "osqp", "q_min": 0, "q_max": 1}}))
        for bad, key in (
            ({"horizon": 0}, "mpc_test.horizon"),
            ({"horizon": 1.5}, "mpc_test.horizon"),
            ({"solver": "cplex"}, "mpc_test.solver"),
            ({"q_min": 2, "q_max": 1}, "mpc_test.q_min"),
        ):
            with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
                validate(OmegaConf.create({"mpc_test": bad}))
    finally:
        CHECKS.pop("mpc_test", None)


def test_the_issue_cases_give_one_line_and_exit_2(tmp_path, capsys):
    """The issue's three cases end in a one-line error, not a traceback."""
    for script, override, line in (
        ("evaluate.py", "env.dt=0", "error: env.dt: must be > 0, got 0.0"),
        ("evaluate.py", "reward.headway_sigma=-1", "error: reward.headway_sigma: must be > 0, got -1.0"),
        ("train.py", "data.train_ratio=1.5", "error: data.train_ratio: must be in (0, 1), got 1.5"),
    ):
        assert run_app(script, override, f"hydra.run.dir={tmp_path}") == 2, override
        assert capsys.readouterr().err.strip().splitlines() == [line]
    assert not (tmp_path / "metrics.json").exists()


@pytest.mark.slow
def test_exit_code_from_the_shell(tmp_path):
    p = subprocess.run(
        [sys.executable, "evaluate.py", "env.a_min=3", f"hydra.run.dir={tmp_path}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 2 and p.stderr.strip() == "error: env.a_min: must be < env.a_max (2.0), got 3.0"


def test_data_tool_validates_too(capsys):
    from eco_torchrl.apps.data import main

    assert main(["stats", "env.dt=0"]) == 2
    assert capsys.readouterr().err.strip() == "error: env.dt: must be > 0, got 0.0"
    assert main(["stats", "data.nonsense=1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "nonsense" in err and "\n" not in err


def test_each_default_lives_in_its_dataclass_only():
    """The YAML files of conf/ select groups and set only what differs from the dataclass defaults
    (params.py, physics/reward.py, apps/config.py): a value written twice could drift."""
    import math

    from eco_torchrl import params as P
    from eco_torchrl.apps import config as C
    from eco_torchrl.apps.config import CONF_DIR
    from eco_torchrl.physics.reward import RewardParams

    groups = {
        "agent": P.AgentConfig,
        "safety": P.SafetyParams,
        "reward": RewardParams,
        "idm": P.IDMParams,
        "logger": P.LoggerConfig,
        "data": P.DataConfig,
        "mpc": P.MPCParams,
        "env": P.EnvConfig,
    }
    tools = {
        "config": C.TrainConfig,
        "evaluate": C.EvalConfig,
        "oracle": C.OracleAppConfig,
        "stress": C.StressConfig,
        "sumo": C.SumoAppConfig,
        "calibrate": C.CalibrateConfig,
    }

    def same(a, b):
        if isinstance(a, dict) or isinstance(b, dict):
            return False  # a block: its keys are compared one by one
        num = (int, float)
        if isinstance(a, num) and isinstance(b, num) and not isinstance(a, bool) and not isinstance(b, bool):
            return float(a) == float(b) or (math.isinf(a) and a == b)
        return a == b

    def repeated(node, default, path):
        for k, v in node.items():
            if k in ("defaults", "hydra") or k not in default:
                continue
            if isinstance(v, dict) and isinstance(default[k], dict):
                yield from repeated(v, default[k], f"{path}.{k}")
            elif same(v, default[k]):
                yield f"{path}.{k}"

    bad = []
    files = [(f, groups[f.parent.name]) for f in Path(CONF_DIR).glob("*/*.yaml") if f.parent.name in groups]
    files += [(Path(CONF_DIR) / f"{n}.yaml", cls) for n, cls in tools.items()]
    for f, cls in files:
        node = OmegaConf.to_container(OmegaConf.load(f) or OmegaConf.create({}))
        bad += list(repeated(node, OmegaConf.to_container(OmegaConf.structured(cls)), f.name))
    assert not bad, bad


STRICT = [
    ("config", "agent.batch_size=1.5", "agent.batch_size", "must be an integer, got 1.5"),
    ("config", "agent.batch_size=true", "agent.batch_size", "must be an integer, got True"),
    ("config", "agent.lr_actor=true", "agent.lr_actor", "must be a number, got True"),
    ("config", "agent.lr_actor=.inf", "agent.lr_actor", "must be a finite number, got inf"),
    ("config", "agent.lr_actor=.nan", "agent.lr_actor", "must be a finite number, got nan"),
    ("config", "agent.compile=1", "agent.compile", "must be true or false, got 1"),
    ("config", "env.far_start_prob=1.5", "env.far_start_prob", "must be in [0, 1], got 1.5"),
    ("config", "agent.target_entropy=.inf", "agent.target_entropy", "must be a finite number"),
    ("config", "agent.compile=null", "agent.compile", "must be true or false, got None"),
    ("config", "agent.batch_size=.nan", "agent.batch_size", "must be an integer, got nan"),
    ("stress", "seed=-1", "seed", "must be in [0, 4294967295], got -1"),
]


@pytest.mark.parametrize("name,override,key,why", STRICT, ids=[b[1] for b in STRICT])
def test_field_constraints_are_checked_strictly_by_pydantic(name, override, key, why):
    """A field's own constraint (params.py, on its type) is checked by pydantic in strict mode: no
    float for an int, no bool for a number or a number for a bool, no inf or nan unless the field allows it
    (on a config read back from a file: plain data, which Hydra's own type check never saw)."""
    k, v = override.split("=", 1)
    cfg = OmegaConf.create(OmegaConf.to_container(_base(name)))
    OmegaConf.update(cfg, k, yaml.safe_load(v), merge=False)
    with pytest.raises(ConfigError) as e:
        validate(cfg)
    assert e.value.key == key and why in e.value.why, str(e.value)


def test_a_field_that_allows_inf_takes_it_and_an_optional_field_takes_null():
    for override in (
        "agent.obs_gap_max=.inf",
        "reward.headway_max=.inf",
        "reward.w_far=0",
        "agent.target_entropy=null",
    ):
        cfg = _with("config", override)
        if override.startswith("reward.headway_max"):
            OmegaConf.update(cfg, "reward.w_far", 0.0, merge=False)  # (the catch-up term needs a finite band)
        validate(cfg)


def test_every_number_and_flag_field_of_every_group_gets_its_check_from_its_type():
    """field_checks covers every int, float and bool field of a dataclass (its constraints or none), so a
    new number field is checked without a line in apps/config.py."""
    import dataclasses as dc
    import typing

    from eco_torchrl import params
    from eco_torchrl.apps.config import field_checks
    from eco_torchrl.physics.reward import RewardParams

    classes = [RewardParams] + [
        c
        for c in vars(params).values()
        if isinstance(c, type) and dc.is_dataclass(c) and c.__module__ == params.__name__
    ]
    for cls in classes:
        hints = typing.get_type_hints(cls)
        numbers = {
            f.name
            for f in dc.fields(cls)
            if hints[f.name] in (int, float, bool, typing.Optional[int], typing.Optional[float])
        }
        assert {c.key for c in field_checks(cls)} == numbers, cls.__name__


def test_a_numpy_integer_is_an_integer_and_a_numpy_float_a_number():
    import numpy as np

    from eco_torchrl.params import AgentConfig, field_tests

    tests = field_tests(AgentConfig)
    assert tests["batch_size"](np.int64(256)) is None and tests["lr_actor"](np.float32(1e-4)) is None
    assert "integer" in tests["batch_size"](np.float64(256.0))
