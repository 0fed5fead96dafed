"""Hydra sweeps (sweeps/*.yaml) end to end on real launchers: joblib and a local Ray instance, each a
2-job sweep with the short budget of test_training.FAST on synthetic events; the SLURM and Optuna
configs compose without a cluster; eco_torchrl.sweeps picks the best run on validation."""

import json
import math
import subprocess
import sys

import pytest
from conftest import FAST, NO_GEN, ROOT

SYNTH = ["data.source=synthetic", "data.split=random"]  # the sweep configs name the real data; tests use synthetic


def _sweep(d, name, *extra, timeout=300, fast=FAST):
    p = subprocess.run(
        [
            sys.executable,
            "train.py",
            "-m",
            "--config-dir",
            "sweeps",
            "--config-name",
            name,
            *SYNTH,
            *fast,
            NO_GEN,  # the jobs' generalization reports: not what a sweep test reads
            f"hydra.sweep.dir={d}",
            *extra,
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert p.returncode == 0, f"sweep {name} failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
    return p


def _check_jobs(d, n):
    from eco_torchrl.report.runs import collect, render

    jobs = sorted(p for p in d.iterdir() if p.is_dir() and p.name.isdigit())
    assert [p.name for p in jobs] == [str(i) for i in range(n)]
    for j in jobs:
        m = json.loads((j / "metrics.json").read_text())
        assert "ecofollower" in m["models"] and m["training"]["episodes"] >= 40
    rows = collect([d], "ecofollower")
    assert len(rows) == n
    text = render(rows, "ecofollower")
    assert f"{n} runs" in text and "**mean**" in text
    return rows


@pytest.mark.slow
def test_joblib_sweep(tmp_path, capsys):
    pytest.importorskip(
        "hydra_plugins.hydra_joblib_launcher", reason="hydra-joblib-launcher not installed (pip install -e '.[sweeps]')"
    )
    p = _sweep(tmp_path, "reward_ablation", "reward.w_fuel=0,1", "seed=0")
    assert "Joblib.Parallel(n_jobs=2" in p.stdout + p.stderr  # really the joblib launcher, 2 processes
    rows = _check_jobs(tmp_path, 2)
    assert {r["overrides"].split()[0] for r in rows} == {"reward.w_fuel=0", "reward.w_fuel=1"}
    # the best run by validation score (train.py's return value, stored in metrics.json)
    from eco_torchrl.apps.sweeps import best_run, val_score

    row, score, n = best_run(tmp_path)
    assert n == 2 and score == max(val_score(tmp_path / s) for s in ("0", "1"))
    from conftest import run_app

    capsys.readouterr()
    rc = run_app("-m eco_torchrl.sweeps", "best", str(tmp_path))
    q = capsys.readouterr()
    assert rc == 0 and row["run"] in q.out and "1 runs" in q.out, q.err


@pytest.mark.slow
def test_ray_sweep(tmp_path):
    pytest.importorskip(
        "hydra_plugins.hydra_ray_launcher", reason="hydra-ray-launcher not installed (pip install -e '.[ray]')"
    )
    pytest.importorskip("ray", reason="ray not installed (pip install -e '.[ray]')")
    p = _sweep(tmp_path, "ray", "seed=0,1")
    assert "(_run_job pid=" in p.stdout + p.stderr  # the jobs' output came back through Ray workers
    rows = _check_jobs(tmp_path, 2)
    assert {r["overrides"].split()[0] for r in rows} >= {"seed=0", "seed=1"}


def _composed(name, *overrides):
    """The sweep config ``name`` composed as train.py -m --config-dir sweeps would, hydra node included."""
    from hydra import compose, initialize_config_dir
    from hydra.core.hydra_config import HydraConfig

    import eco_torchrl.apps.config  # noqa: F401  (the typed schema)

    with initialize_config_dir(config_dir=str(ROOT / "sweeps"), version_base="1.3"):
        cfg = compose(
            name, overrides=[f"hydra.searchpath=[file://{ROOT / 'conf'}]", *overrides], return_hydra_config=True
        )
    HydraConfig.instance().set_config(cfg)  # for ${hydra:...} in the job config
    return cfg


def _job(cfg):
    from omegaconf import open_dict

    job = cfg.copy()
    with open_dict(job):
        del job["hydra"]
    return job  # (its schema kept: the tool's)


def test_slurm_config_composes():
    pytest.importorskip(
        "hydra_plugins.hydra_submitit_launcher",
        reason="hydra-submitit-launcher not installed (pip install -e '.[sweeps]')",
    )
    from eco_torchrl.apps.config import validate

    c = _composed("slurm", "hydra.launcher.partition=cpu", "hydra.launcher.cpus_per_task=8", "hydra.launcher.mem_gb=16")
    L = c.hydra.launcher
    assert L._target_.endswith("SlurmLauncher")
    assert (L.partition, L.cpus_per_task, L.mem_gb, L.timeout_min, L.gpus_per_node) == ("cpu", 8, 16, 720, 0)
    assert c.threads == 8  # torch threads follow the CPUs SLURM gives each job
    assert str(c.hydra.sweeper.params.seed) == "0,1,2,3,4"
    validate(_job(c))


def test_optuna_config_composes():
    pytest.importorskip(
        "hydra_plugins.hydra_optuna_sweeper", reason="hydra-optuna-sweeper not installed (pip install -e '.[sweeps]')"
    )
    c = _composed("optuna")
    S = c.hydra.sweeper
    assert S._target_.endswith("OptunaSweeper") and S.direction == "maximize" and S.sampler.seed == 0
    assert set(S.params) == {"agent.lr_actor", "agent.lr_critic", "agent.tau", "agent.sigma_init", "agent.batch_size"}


@pytest.mark.slow
def test_optuna_objective_is_validation_score(tmp_path):
    """One Optuna trial end to end: the value Optuna maximises is the run's validation score (not a test number)."""
    pytest.importorskip(
        "hydra_plugins.hydra_optuna_sweeper", reason="hydra-optuna-sweeper not installed (pip install -e '.[sweeps]')"
    )
    import yaml

    # FAST without agent.batch_size: a key given on the command line is fixed, not searched
    _sweep(
        tmp_path, "optuna", "hydra.sweeper.n_trials=1", fast=[o for o in FAST if not o.startswith("agent.batch_size=")]
    )
    best = yaml.safe_load((tmp_path / "optimization_results.yaml").read_text())
    m = json.loads((tmp_path / "0" / "metrics.json").read_text())
    assert best["best_value"] == pytest.approx(m["training"]["best_val_score"])
    assert max(v["score"] for v in m["training"]["validation"]) == pytest.approx(best["best_value"])
    assert set(best["best_params"]) == {
        "agent.lr_actor",
        "agent.lr_critic",
        "agent.tau",
        "agent.sigma_init",
        "agent.batch_size",
    }


@pytest.mark.parametrize(
    "name",
    [
        "seeds",
        "fuel_weight",
        "reward_ablation",
        "reward_ablation_ttc",
        "reward_ablation_headway",
        "reward_ablation_jerk",
        "split_ratio",
        "algo",
        "agents",
        "ray",
    ],
)
def test_sweep_configs_compose(name):
    """Every local sweep composes into a valid training config with its sweep parameters."""
    if name != "seeds" and name != "fuel_weight":
        pytest.importorskip(
            "hydra_plugins.hydra_joblib_launcher",
            reason="hydra-joblib-launcher not installed (pip install -e '.[sweeps]')",
        )
    if name == "ray":
        pytest.importorskip(
            "hydra_plugins.hydra_ray_launcher", reason="hydra-ray-launcher not installed (pip install -e '.[ray]')"
        )
    from eco_torchrl.apps.config import validate

    c = _composed(name)
    assert c.hydra.sweeper.params and c.data.source == "ngsim"
    validate(_job(c))
    if name.startswith("reward_ablation_"):
        w = name.split("_")[-1]
        assert (
            str(c.hydra.sweeper.params[f"reward.w_{w}"]) == "0,0.5,2,4"
            and str(c.hydra.sweeper.params["reward.w_fuel"]) == "1"
        )


def test_sweeps_best_bad_dir(tmp_path, capsys):
    """No scored run (or no directory): one error line, exit 2."""
    from conftest import run_app

    for d in (tmp_path, tmp_path / "missing"):
        rc = run_app("-m eco_torchrl.sweeps", "best", str(d))
        err = capsys.readouterr().err
        assert rc == 2 and err.startswith("error: dir: ") and len(err.splitlines()) == 1, err


@pytest.mark.slow
def test_a_populations_members_each_write_a_wandb_run_of_the_sweeps_group(tmp_path):
    """The seeds sweep as one population (hydra/launcher=population) logs as a sweep is logged: one offline
    wandb run per member, all in the sweep's group, each named by its overrides, with its own config (its
    seed) and its own curves."""
    fast = [o for o in FAST if o != "logger=csv"]  # the sweep file's own logger: wandb, offline
    _sweep(tmp_path, "seeds", "hydra/launcher=population", "seed=0,1", fast=fast)
    from conftest import wandb_runs

    runs = wandb_runs(tmp_path)
    assert len(runs) == 2 and {r["dir"].parents[1].name for r in runs} == {"0", "1"}
    assert len({r["group"] for r in runs}) == 1 and runs[0]["group"] == f"seeds@{tmp_path}"
    for r in runs:
        seed = r["config"]["seed"]
        assert r["dir"].parents[1].name == str(seed) and f"seed={seed}" in r["name"]
        assert f"seed={seed}" in r["config"]["overrides"]
        train = [h for h in r["history"] if "train/loss_actor" in h]
        assert train and all(math.isfinite(h["train/loss_actor"]) for h in train)
        assert any("val/score" in h for h in r["history"]) and any(
            "test/fuel_saving_vs_human_pct" in h for h in r["history"]
        )
