"""Fuel models: the registry, the torch PHEMlight5 against SUMO, SUMO's runner, the fuel_models table,
and reward.fuel_model. Tests that need SUMO skip without it (pip install -e '.[sumo]')."""

import json
import math

import pytest
import torch
from conftest import needs_data
from omegaconf import OmegaConf

from eco_torchrl.physics import vt_micro_fuel_rate
from eco_torchrl.physics.fuel_models import (
    FUEL_MODELS,
    PETROL_DENSITY_G_PER_L,
    FuelModelError,
    fuel_model,
    fuel_rate,
    reward_scale_factor,
    sumo_home,
)

SUMO_MISSING = (
    "SUMO not installed: pip install -e '.[sumo]' (eclipse-sumo ships emissionsDrivingCycle and its emission data)"
)


@pytest.fixture(scope="module")
def sumo():
    pytest.importorskip("sumo", reason=SUMO_MISSING)
    from eco_torchrl.sumo import have_sumo

    if not have_sumo():
        pytest.skip(SUMO_MISSING)
    return sumo_home()


def test_registry_names():
    assert set(FUEL_MODELS) == {"vt_micro", "hbefa3", "hbefa4", "phemlight", "phemlight5"}
    assert fuel_model("hbefa4").sumo_class == "HBEFA4/PC_petrol_Euro-4"
    assert fuel_model("phemlight5").sumo_class == "PHEMlight5/PC_EU4_G"
    assert fuel_model("HBEFA4/PC_diesel_Euro-6").sumo_class == "HBEFA4/PC_diesel_Euro-6"  # other classes
    with pytest.raises(FuelModelError, match="unknown fuel model 'copert'"):
        fuel_model("copert")
    with pytest.raises(FuelModelError, match="no torch implementation"):
        fuel_rate("hbefa4", torch.ones(1), torch.zeros(1))
    with pytest.raises(FuelModelError, match="cannot drive the reward"):
        reward_scale_factor("hbefa3")


def test_resolve_fuel_models_checks_names():
    from eco_torchrl.evaluation.fuel import resolve_fuel_models

    assert resolve_fuel_models(["vt_micro"]) == ["vt_micro"]
    assert resolve_fuel_models(None)[0] == "vt_micro"
    for bad, msg in (
        (["vt_micro", "nope"], "unknown fuel model 'nope'"),
        ([], "empty"),
        (["vt_micro", "vt_micro"], "duplicate"),
    ):
        with pytest.raises(FuelModelError, match=msg):
            resolve_fuel_models(bad)


def test_vt_micro_entry_is_vt_micro_and_reward_scale_unchanged():
    v, a = torch.linspace(0, 30, 50), torch.linspace(-3, 3, 50)
    assert torch.equal(fuel_rate("vt_micro", v, a, -1.5, 3.0), vt_micro_fuel_rate(v, a, -1.5, 3.0))
    from eco_torchrl.physics.reward import RewardParams

    p = RewardParams()
    assert p.fuel_model == "vt_micro" and p.fuel_scale_effective == p.fuel_scale == 5.0  # exactly: the golden run
    old = RewardParams.from_cfg({k: getattr(p, k) for k in p.__dataclass_fields__ if k != "fuel_model"})
    assert old.fuel_model == "vt_micro"  # a checkpoint config written before the key existed
    with pytest.raises(FuelModelError):
        RewardParams.from_cfg({"fuel_model": "hbefa4"})
    assert fuel_model("vt_micro").grams == PETROL_DENSITY_G_PER_L / 1000


def _trajs(v, a, length, gap=None):
    v, a = torch.as_tensor(v, dtype=torch.float64), torch.as_tensor(a, dtype=torch.float64)
    return {
        "v": v,
        "accel": a,
        "gap": torch.full_like(v, 10.0) if gap is None else gap,
        "rel": torch.zeros_like(v),
        "length": torch.as_tensor(length),
    }


def _env_cfg():
    return OmegaConf.create({"dt": 0.1, "fuel_a_min": -1.5, "fuel_a_max": 3.0})


def test_fuel_model_metrics_units_and_collided_events():
    from eco_torchrl.evaluation.fuel import fuel_model_metrics

    T = 6
    human = _trajs(torch.full((3, T), 10.0), torch.zeros(3, T), [6, 6, 4])
    gap = torch.full((3, T), 10.0)
    gap[1, 3] = -0.5  # the model collides in event 1
    model = _trajs(torch.full((3, T), 8.0), torch.zeros(3, T), [6, 4, 4], gap)
    res = fuel_model_metrics({"human": human, "rl": model}, ["vt_micro"], _env_cfg(), progress=False)
    h, m = res["human"]["vt_micro"], res["rl"]["vt_micro"]
    rate_h = float(vt_micro_fuel_rate(torch.tensor(10.0, dtype=torch.float64), torch.tensor(0.0, dtype=torch.float64)))
    rate_m = float(vt_micro_fuel_rate(torch.tensor(8.0, dtype=torch.float64), torch.tensor(0.0, dtype=torch.float64)))
    g = PETROL_DENSITY_G_PER_L / 1000
    # steps t = 0..L-2: 5 + 5 + 3 for the human
    assert h["fuel_total_g"] == pytest.approx(13 * 0.1 * rate_h * g)
    assert h["fuel_per_km_g"] == pytest.approx(13 * 0.1 * rate_h * g / (13 * 1.0 / 1000))
    assert m["events_compared"] == 2 and h["events_compared"] == 3 and h["saving_vs_human_pct"] == 0.0
    # events 0 and 2 only: 5 + 3 steps each
    assert m["saving_vs_human_pct"] == pytest.approx(100 * (1 - rate_m / rate_h))
    assert m["per_km_saving_vs_human_pct"] == pytest.approx(100 * (1 - (rate_m / 8.0) / (rate_h / 10.0)))


# ---------------------------------------------------------------- with SUMO
def test_phemlight5_matches_sumo_on_a_grid(sumo):
    from eco_torchrl.evaluation.fuel import grid_check

    assert grid_check(["phemlight5"]) < 0.01


def test_phemlight5_reads_sumo_files(sumo):
    from eco_torchrl.physics.fuel_models import phemlight5

    m = phemlight5()
    veh = json.loads((sumo / "data/emissions/PHEMlight5/PC_EU4_G.PHEMLight.veh").read_text(encoding="utf-8-sig"))
    assert m.p_rated == veh["EngineData"]["ICEData"]["Prated"] and m.mass == veh["VehicleData"]["Mass"]
    idle = [
        ln
        for ln in (sumo / "data/emissions/PHEMlight5/PC_EU4_G_FC.csv").read_text(encoding="utf-8-sig").splitlines()
        if ln.startswith("idle")
    ][0]
    rate = m(torch.tensor([0.0, 15.0, 15.0]), torch.tensor([0.0, -1.5, 0.0]))
    assert float(rate[0]) == pytest.approx(float(idle.split(",")[1]) * m.p_rated / 3600)
    assert float(rate[1]) == 0.0 and float(rate[2]) > 0  # no fuel while coasting
    assert fuel_rate("PHEMlight5/PC_EU4_D_MW", torch.tensor([15.0]), torch.tensor([0.0])).item() > 0  # another class


def test_sumo_rows_are_independent(sumo):
    from eco_torchrl.sumo.emissions import SumoError, fuel_rates

    v = torch.tensor([0.0, 3.0, 10.0, 10.0, 25.0, 25.0]).numpy()
    a = torch.tensor([0.0, 1.0, 0.0, -2.5, 0.5, -0.2]).numpy()
    r = fuel_rates(v, a, "HBEFA4/PC_petrol_Euro-4")
    assert (fuel_rates(v[::-1], a[::-1], "HBEFA4/PC_petrol_Euro-4")[::-1] == r).all()
    assert fuel_rates(v[2:3], a[2:3], "HBEFA4/PC_petrol_Euro-4")[0] == r[2]
    assert r[3] == 0.0 and r[0] > 0  # coasting: zero; standing: idle
    with pytest.raises(SumoError, match="PC_nothing"):
        fuel_rates(v, a, "HBEFA4/PC_nothing")


def test_fuel_model_metrics_with_sumo(sumo):
    from eco_torchrl.evaluation.fuel import fuel_model_metrics
    from eco_torchrl.sumo.emissions import fuel_rates

    v = torch.tensor([[10.0, 11.0, 12.0, 12.0], [5.0, 5.0, 4.0, 0.0]])
    a = torch.tensor([[1.0, 1.0, 0.0, 0.0], [0.0, -1.0, -4.0, 0.0]])
    human = _trajs(v, a, [4, 4])
    res = fuel_model_metrics(
        {"human": human, "x": _trajs(v * 0.9, a, [4, 4])}, ["hbefa4", "phemlight5"], _env_cfg(), progress=False
    )
    step = torch.zeros(2, 4, dtype=torch.bool)
    step[:, :3] = True
    mg = fuel_rates(v[step].numpy(), a[step].numpy(), "HBEFA4/PC_petrol_Euro-4")
    assert res["human"]["hbefa4"]["fuel_total_g"] == pytest.approx(mg.sum() * 0.1 / 1000)  # rate x 0.1 s, not 1 s
    ph = fuel_rates(v[step].numpy(), a[step].numpy(), "PHEMlight5/PC_EU4_G")
    assert res["human"]["phemlight5"]["fuel_total_g"] == pytest.approx(
        ph.sum() * 0.1 / 1000, rel=1e-4
    )  # SUMO's per-step output is rounded to 6 significant digits
    assert math.isfinite(res["x"]["hbefa4"]["saving_vs_human_pct"])


def test_env_reward_under_phemlight5(sumo, synthetic_events):
    from eco_torchrl.env import CarFollowingEnv
    from eco_torchrl.physics.fuel_models import phemlight5

    env = CarFollowingEnv(synthetic_events, {"fuel_model": "phemlight5"}, batch_size=4, seed=0)
    td = env.reset()
    v = td["state"][:, 0].clone()
    td["action"] = torch.full((4, 1), 0.5)
    out = env.step(td)["next"]
    assert torch.allclose(out["fuel"].squeeze(-1), phemlight5()(v, torch.full((4,), 0.5)))
    assert env.p.fuel_scale_effective == pytest.approx(5.0 * reward_scale_factor("phemlight5"))


def test_a_mix_of_reward_models_is_their_weighted_sum_at_vt_micros_scale():
    """reward.fuel_model=mix:<w>*<model>+...: each model's rate at VT-Micro's scale on the training humans
    (divided by its reward_scale_factor), weighted; with weights summing to 1 the human mean is VT-Micro's.
    A bad mix is one config error line."""
    from eco_torchrl.apps.config import ConfigError, compose, validate
    from eco_torchrl.physics.fuel_models import fuel_rate

    v, a = torch.linspace(0.0, 25.0, 51), torch.linspace(-3.0, 3.0, 51)
    same = "mix:0.3*vt_micro+0.7*vt_micro"
    assert torch.allclose(fuel_rate(same, v, a), fuel_rate("vt_micro", v, a))
    assert reward_scale_factor(same) == pytest.approx(1.0)
    assert reward_scale_factor("mix:1*vt_micro+1*vt_micro") == pytest.approx(2.0)
    validate(compose("config", [f"reward.fuel_model={same}"]))
    for bad in ("mix:", "mix:0.5*vt_micro+x*vt_micro", "mix:0.5*hbefa4", "mix:-1*vt_micro", "mix:0.5vt_micro"):
        with pytest.raises(ConfigError, match="reward.fuel_model: must be one of .*mix:"):
            validate(compose("config", [f"reward.fuel_model={bad}"]))
    if sumo_home() is not None:  # PHEMlight5 reads SUMO's data files
        mix = "mix:0.5*vt_micro+0.5*phemlight5"
        want = 0.5 * fuel_rate("vt_micro", v, a) + 0.5 * fuel_rate("phemlight5", v, a) / reward_scale_factor(
            "phemlight5"
        )
        assert torch.allclose(fuel_rate(mix, v, a), want)


@needs_data
def test_reward_balance_constants_are_the_training_humans(data_dir):
    """FuelModel.human_mean_rate is what `python -m eco_torchrl.fuel_report calibrate data=ngsim` measures."""
    from eco_torchrl.apps.config import compose
    from eco_torchrl.data import build_splits
    from eco_torchrl.evaluation.fuel import human_mean_rates

    names = ["vt_micro"] + (["phemlight5"] if sumo_home() is not None else [])
    sp = build_splits(compose("evaluate", ["data=ngsim", f"data.dir={data_dir}"]).data)
    for n, r in human_mean_rates(sp.train, names).items():
        assert r == pytest.approx(FUEL_MODELS[n].human_mean_rate, rel=1e-5), (
            n
        )  # the recorded constant has 6 significant digits


# ---------------------------------------------------------------- the apps
def _run(*args):
    import subprocess
    import sys

    from conftest import ROOT

    return subprocess.run([sys.executable, "evaluate.py", *args], cwd=ROOT, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize(
    "arg, key", [("fuel_models=[vt_micro,copert]", "fuel_models"), ("reward.fuel_model=hbefa3", "reward.fuel_model")]
)
def test_bad_fuel_config_is_one_error_line(capsys, arg, key):
    from eco_torchrl.apps.config import compose
    from eco_torchrl.apps.evaluate import check_fuel_config

    with pytest.raises(SystemExit) as e:
        check_fuel_config(compose("config", [arg]))
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {key}: "), err


@pytest.mark.slow
def test_evaluate_fuel_models_table(sumo, tmp_path):
    p = _run("data.n_events=40", "policy=idm", "fuel_models=[vt_micro,hbefa4,phemlight5]", f"hydra.run.dir={tmp_path}")
    assert p.returncode == 0, p.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["fuel_models"] == ["vt_micro", "hbefa4", "phemlight5"]
    for row in ("human", "idm"):
        for model in m["fuel_models"]:
            d = m["models"][row]["fuel_models"][model]
            assert set(d) >= {"fuel_total_g", "fuel_per_km_g", "saving_vs_human_pct", "per_km_saving_vs_human_pct"}
    idm = m["models"]["idm"]
    # VT-Micro in grams: the main table's litres x the petrol density, and the same saving
    assert idm["fuel_models"]["vt_micro"]["fuel_total_g"] == pytest.approx(idm["fuel_total_l"] * PETROL_DENSITY_G_PER_L)
    assert idm["fuel_models"]["vt_micro"]["saving_vs_human_pct"] == pytest.approx(idm["fuel_saving_vs_human_pct"])
    assert "HBEFA4 PC_petrol_Euro-4" in (tmp_path / "table.md").read_text()


@pytest.mark.parametrize("with_sumo", [False, True])
def test_no_fuel_model_reads_a_command_that_did_not_happen(with_sumo, request):
    """A follower held at a standstill behind the filter burns the same under every fuel model whether
    it is told to brake at -2 m/s^2 or to hold (a = 0): the models read the realised acceleration
    (0), never the command. (HBEFA4 and the PHEMlight models burn nothing while decelerating, so a
    command read as motion would look like an 88 % saving.)"""
    import numpy as np
    from tensordict.nn import TensorDictModule

    from eco_torchrl.apps.config import compose
    from eco_torchrl.data import from_arrays
    from eco_torchrl.env.rollout import env_trajectories
    from eco_torchrl.env.safety import filter_params
    from eco_torchrl.evaluation.fuel import per_event_fuel_g

    if with_sumo:
        request.getfixturevalue("sumo")
    names = ["vt_micro", "hbefa3", "hbefa4", "phemlight", "phemlight5"] if with_sumo else ["vt_micro"]
    cfg = compose("evaluate", [])
    T = 40
    ev = np.stack([np.full(T, 30.0), np.zeros(T), np.zeros(T), np.zeros(T)], 1)  # at rest, 30 m behind a stopped car
    es = from_arrays([ev], ["standing"], "unit")

    def told(a):
        return TensorDictModule(
            lambda obs: torch.full_like(obs[..., :1], a), in_keys=["observation"], out_keys=["action"]
        )

    safety = filter_params(cfg.safety)
    brake = env_trajectories(es, told(-2.0), cfg.env, cfg.reward, safety=safety)
    hold = env_trajectories(es, told(0.0), cfg.env, cfg.reward, safety=safety)
    assert torch.all(brake["accel_cmd"][0, : T - 1] == -2.0) and torch.all(brake["v"] == 0)
    fb, _ = per_event_fuel_g({"brake": brake}, names, cfg.env, progress=False)
    fh, _ = per_event_fuel_g({"hold": hold}, names, cfg.env, progress=False)
    for n in names:
        assert float(fh["hold"][n][0]) > 0, n  # idling burns fuel under every model
        assert float(fb["brake"][n][0]) == pytest.approx(float(fh["hold"][n][0]), rel=1e-9), (
            n
        )  # float64 sums of the same idle rates
