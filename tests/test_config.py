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

from eco_torchrl.apps.config import SCHEMAS, ConfigError, compose, load, validate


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
    ("config", "agent.renorm_momentum=0", "agent.renorm_momentum", "> 0"),
    ("evaluate", "env.dt=0", "env.dt", "> 0"),
    ("evaluate", "env.dt=inf", "env.dt", "finite"),
    ("evaluate", "env.dt=nan", "env.dt", "finite"),
    ("evaluate", "reward.headway_sigma=-1", "reward.headway_sigma", "> 0"),
    ("evaluate", "reward.w_fuel=-1", "reward.w_fuel", ">= 0"),
    ("evaluate", "reward.headway_max=0", "reward.headway_max", "> 0"),
    ("evaluate", "data.train_ratio=1.5", "data.train_ratio", "got 1.5"),
    ("evaluate", "data.train_ratio=0", "data.train_ratio", "must be > 0, got 0.0"),
    ("evaluate", "data.val_fraction=1", "data.val_fraction", "must be < 1, got 1.0"),
    ("evaluate", "data.source=csv", "data.source", "synthetic, ngsim, files"),
    ("evaluate", "data.split=paper", "data.split", "needs the real data"),
    ("evaluate", "data.min_length=1", "data.min_length", ">= 2"),
    ("evaluate", "data.source=files", "data.files", "needs data.files"),
    ("evaluate", "data.n_events=0", "data.n_events", ">= 1"),
    ("evaluate", "data.split_seed=-1", "data.split_seed", "must be >= 0, got -1"),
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
    ("evaluate", "seed=-1", "seed", "must be >= 0, got -1"),
    ("config", "episodes=0", "episodes", ">= 1"),
    ("config", "eval_interval=0", "eval_interval", ">= 1"),
    ("config", "threads=-1", "threads", ">= 0"),
    ("config", "select_max_lag_pct=-1", "select_max_lag_pct", ">= 0"),
    ("config", "agent.batch_size=0", "agent.batch_size", ">= 1"),
    ("config", "agent.buffer_size=100", "agent.buffer_size", ">= agent.batch_size (256)"),
    ("config", "agent.gamma=1", "agent.gamma", "must be < 1, got 1.0"),
    ("config", "agent.tau=0", "agent.tau", "must be > 0, got 0.0"),
    ("config", "agent.lr_actor=0", "agent.lr_actor", "> 0"),
    ("config", "agent.noise=brown", "agent.noise", "ou, gaussian"),
    ("config", "agent.sigma_end=2", "agent.sigma_end", "<= agent.sigma_init (1.096)"),
    ("config", "agent.anneal_frac=2", "agent.anneal_frac", "must be <= 1, got 2.0"),
    ("config", "agent.updates_per_batch=0", "agent.updates_per_batch", ">= 1"),
    ("config", "agent.actor_hidden=[64,0]", "agent.actor_hidden[1]", "must be >= 1, got 0"),
    ("config", "logger.backend=tensorboard", "logger.backend", "wandb, csv, none"),
    ("config", "logger.mode=sometimes", "logger.mode", "offline"),
    ("config", "name=''", "name", "non-empty"),
    ("config", "env.preview_noise_corr_s=2", "env.preview_noise_corr_s", "needs env.preview_noise > 0"),
    ("config", "val_stress.seed=5", "val_stress.seed", "validation seeds, in [1000, 2000)"),
    ("config", "data.mixture=[{kind: stress, seed: 3}]", "data.mixture[0].seed", "training seeds"),
    ("config", "data.mixture=[{kind: stress, families: []}]", "data.mixture[0].families", "non-empty"),
    ("config", "env.obs=[v, gap, radar]", "env.obs[2]", "must be one of v, gap, rel"),
    ("config", "reward.fuel_model=diesel", "reward.fuel_model", "vt_micro, phemlight5, power:<vehicle> or mix:"),
    ("config", "agent.bc_weight=1", "agent.bc_weight", "needs agent.demo_oracle"),
    ("config", "generalization_suite.energy_models=[nope]", "generalization_suite.energy_models", "unknown fuel model"),
    ("stress", "seed=2500", "seed", "must be one of the evaluation seeds"),
    ("stress", "compare=[a]", "compare", "needs checkpoint="),
    ("sumo", "mode=policy", "checkpoint", "needs checkpoint="),
    ("oracle", "oracle.objective=power:tesla_model3", "oracle.objective", "torch solver only"),
    ("oracle", "env.a_max=3.5", "env.a_max", "a_max <= env.fuel_a_max"),
    ("calibrate", "calibrate.population=2", "calibrate.population", ">= 4 candidates"),
    ("calibrate", "calibrate.bounds.T=[2, 1]", "calibrate.bounds.T", "lo < hi"),
]


@functools.cache
def _base(name):
    return compose(name)


def _with(name, override):
    """``compose(name, [override])``, faster where it can: the override set on a copy of the composed config."""
    if "{" in override:  # a list of groups: Hydra's own merge
        return compose(name, [override])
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


ISSUE_CASES = [  # what a new user types, and the one line it gets (issue 39)
    ("train.py", "reward.w_fule=2", "error: reward.w_fule: no such key (did you mean reward.w_fuel?)"),
    ("train.py", "agent=ppo", "error: agent: no option 'ppo' (choose crossq, ddpg, redq, sac, td3, tqc)"),
    ("train.py", "reward.w_fuel=abc", "error: reward.w_fuel: must be a number, got 'abc'"),
    ("train.py", "env.dt=0", "error: env.dt: must be > 0, got 0.0"),
    ("train.py", "logger.mode=onine", "error: logger.mode: must be one of offline, online, disabled, got 'onine'"),
    ("train.py", "agnt=ddpg", "error: agnt: no such key (did you mean agent?)"),
    ("train.py", "+reward.w_fule=2", "error: reward.w_fule: no such key (did you mean reward.w_fuel?)"),
    ("train.py", "data.train_ratio=1.5", "error: data.train_ratio: must be < 1, got 1.5"),
    ("evaluate.py", "reward.headway_sigma=-1", "error: reward.headway_sigma: must be > 0, got -1.0"),
    ("evaluate.py", "policy=lqr", "error: policy: must be one of human, idm, all, checkpoint, mpc, got 'lqr'"),
    (
        "evaluate.py",
        "data=ngsm",
        "error: data: no option 'ngsm' (did you mean ngsim?) (choose files, ngsim, synthetic)",
    ),
]


@pytest.mark.parametrize("script,override,line", ISSUE_CASES, ids=[c[1] for c in ISSUE_CASES])
def test_a_bad_command_line_gives_one_line_exit_2_and_no_run_dir(script, override, line, tmp_path, capsys):
    """Hydra's composition errors and the value checks alike, before Hydra makes the run dir (--cfg job too)."""
    out = tmp_path / "run"
    for extra in ([], ["--cfg", "job"]):
        assert run_app(script, override, f"hydra.run.dir={out}", *extra) == 2, override
        assert capsys.readouterr().err.strip().splitlines() == [line]
        assert not out.exists()


def test_a_multirun_is_validated_value_by_value(capsys):
    """Each value of a sweep, on the command line or in a sweep file, is checked before any job starts."""
    from eco_torchrl.apps.common import precheck

    for argv, line in (
        (["-m", "seed=0,1", "env.dt=0.1,0"], "error: env.dt: must be > 0, got 0.0"),
        (["-m", "agent.tau=interval(0.001, 2)"], "error: agent.tau: must be <= 1, got 2.0"),
        (["-m", "--config-dir", "sweeps", "--config-name", "seeds", "agent.noise=brown"], "error: agent.noise"),
    ):
        with pytest.raises(SystemExit) as e:
            precheck("config", argv)
        assert e.value.code == 2 and capsys.readouterr().err.strip().startswith(line), argv
    for f in sorted((ROOT / "sweeps").glob("*.yaml")):  # every shipped sweep passes, each of its values
        try:
            precheck("config", ["-m", "--config-dir", str(ROOT / "sweeps"), "--config-name", f.stem])
        except SystemExit:
            err = capsys.readouterr().err
            assert "a Hydra plugin: pip install" in err, (f.name, err)  # its launcher or sweeper: an absent extra


def _leaves(node, path=""):
    for k, v in node.items():
        if isinstance(v, dict) and v and k != "bounds":
            yield from _leaves(v, f"{path}{k}.")
        else:
            yield f"{path}{k}", v


def _wrong_type(v):
    """A value of another type than the default ``v`` (a mapping for an unset optional key)."""
    if isinstance(v, bool):
        return "maybe", 1
    if isinstance(v, (int, float)):
        return "abc", "abc"
    if isinstance(v, str):
        return "[1]", [1]
    return ("abc", "abc") if v is not None else ("{a: 1}", {"a": 1})


@pytest.mark.parametrize("name", list(SCHEMAS))
def test_every_key_of_every_tool_refuses_a_wrong_value_in_one_line(name, capsys):
    """Every schema key, each given a value of a wrong type: on the command line (Hydra's type check or
    pydantic's) one line naming the key and exit 2; in plain data read back from a file (no Hydra), pydantic's."""
    from eco_torchrl.apps.common import precheck

    base = OmegaConf.to_container(compose(name))
    schema = SCHEMAS[name]
    for key, default in _leaves(base):
        cli, data = _wrong_type(default)
        with pytest.raises(SystemExit) as e:
            precheck(name, [f"{key}={cli}"])
        err = capsys.readouterr().err.strip().splitlines()
        assert e.value.code == 2 and len(err) == 1 and err[0].startswith(f"error: {key}"), (key, err)
        bad = copy.deepcopy(base)
        *groups, last = key.split(".")
        node = functools.reduce(lambda n, g: n[g], groups, bad)
        node[last] = data
        with pytest.raises(ConfigError) as e:
            load(bad, schema)
        assert e.value.key.startswith(key), (key, str(e.value))


TOOL_CASES = [  # each python -m eco_torchrl.<tool> entry point that takes overrides, with its leading arguments
    ("-m eco_torchrl.oracle", []),
    ("-m eco_torchrl.stress", []),
    ("-m eco_torchrl.sumo", ["idm"]),
    ("-m eco_torchrl.calibrate", []),
    ("-m eco_torchrl.data", ["stats"]),
    ("-m eco_torchrl.fuel_report", ["calibrate"]),
    ("-m eco_torchrl.bench", ["idm"]),
    ("-m eco_torchrl.report", ["figures"]),
    ("evaluate.py", []),
]


@pytest.mark.parametrize("tool,lead", TOOL_CASES, ids=[" ".join([t[0].split()[-1], *t[1]]) for t in TOOL_CASES])
def test_every_entry_point_gives_one_line_for_a_bad_key_option_and_type(tool, lead, tmp_path, capsys):
    for override, start in (
        ("reward.w_fule=2", "error: reward.w_fule: no such key (did you mean reward.w_fuel?)"),
        ("idm=nope", "error: idm: no option 'nope'"),
        ("env.dt=abc", "error: env.dt: must be a number, got 'abc'"),
        ("env.dt=0", "error: env.dt: must be > 0, got 0.0"),
    ):
        assert run_app(tool, *lead, override, f"hydra.run.dir={tmp_path / 'run'}") == 2, (tool, override)
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(start), (tool, override, err)
        assert not (tmp_path / "run").exists()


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
    ("config", "env.far_start_prob=1.5", "env.far_start_prob", "must be <= 1, got 1.5"),
    ("config", "agent.target_entropy=.inf", "agent.target_entropy", "must be a finite number"),
    ("config", "agent.compile=null", "agent.compile", "must be true or false, got None"),
    ("config", "agent.batch_size=.nan", "agent.batch_size", "must be an integer, got nan"),
    ("stress", "seed=-1", "seed", "must be one of the evaluation seeds"),
    ("config", "agent.lr_actor=1e-3x", "agent.lr_actor", "must be a number, got '1e-3x'"),
    ("config", "agent.nosie=ou", "agent.nosie", "no such key (did you mean agent.noise?)"),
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
        load(cfg, SCHEMAS[name])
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


def test_the_key_reference_page_is_up_to_date_and_names_every_key():
    """docs/reference/config.md is generated from the dataclasses (python -m eco_torchrl.reference): a
    field added, changed or explained differently without regenerating it fails here; and every key of
    every tool has a meaning (the comment beside or above its field)."""
    from eco_torchrl.apps.reference import PAGE, _flat, page

    assert PAGE.read_text() == page() + "\n", "run: python -m eco_torchrl.reference"
    for name, schema in SCHEMAS.items():
        keys = {r[0]: r for r in _flat(schema, "")}
        assert set(keys) == {k for k, _ in _leaves(OmegaConf.to_container(compose(name)))}, name
        assert not [k for k, r in keys.items() if not r[4]], (name, "keys without a meaning")
        for key in keys:
            assert f"`{key}`" in PAGE.read_text() or f"`{key.rpartition('.')[2]}`" in PAGE.read_text()


def test_help_prints_every_key_of_the_tool(capsys):
    assert run_app("train.py", "--help") == 0
    out = capsys.readouterr().out
    assert "agent.lr_actor=0.0001  (number; > 0)" in out and "reward.w_fuel=1.0" in out and "agent: crossq, ddpg" in out


def test_a_tool_without_hydra_run_dir_gets_its_default_run_dir():
    from eco_torchrl.apps.common import compose_tool

    cfg, out = compose_tool("stress", ["n_per_family=2"])
    assert out.parent == Path("outputs") / "stress" and out.name[:4].isdigit() and cfg.n_per_family == 2
    assert compose_tool("stress", ["hydra.run.dir=somewhere"])[1] == Path("somewhere")
