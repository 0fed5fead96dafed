"""FASTSim's vehicles as energy models (``fuel_models=[..., fastsim:<vehicle>]``): the names, the ramp
rule, trace misses, a hybrid's charge-sustaining energy, the evaluate table. They skip without
FASTSim (pip install -e '.[fastsim]')."""

import json

import numpy as np
import pytest

from eco_torchrl.physics.fuel_models import FuelModelError, fuel_model

FASTSIM_MISSING = "FASTSim not installed: pip install -e '.[fastsim]' (NREL FASTSim 3, its vehicle files)"
CONV, HEV, BEV = "2012_Ford_Fusion", "2016_TOYOTA_Prius_Two", "2022 Tesla Model 3 RWD thrml"


@pytest.fixture(scope="module")
def fs():
    pytest.importorskip("fastsim", reason=FASTSIM_MISSING)
    from eco_torchrl.vehicles import fastsim_energy

    return fastsim_energy


def test_fastsim_names_parse_without_fastsim():
    m = fuel_model("fastsim:2022 Tesla Model 3 RWD thrml")
    assert m.fastsim == "2022 Tesla Model 3 RWD thrml" and m.torch_rate is None and m.sumo_class is None
    with pytest.raises(FuelModelError, match="name the vehicle"):
        fuel_model("fastsim:")


def test_unknown_vehicle_is_a_clear_error(fs):
    from eco_torchrl.evaluation.fuel import resolve_fuel_models

    assert resolve_fuel_models([f"fastsim:{CONV}", f"fastsim:{CONV}.yaml"]) == [
        f"fastsim:{CONV}",
        f"fastsim:{CONV}.yaml",
    ]  # with or without the file's suffix
    with pytest.raises(FuelModelError, match="unknown FASTSim vehicle 'Trabant'.*2012_Ford_Fusion"):
        resolve_fuel_models(["vt_micro", "fastsim:Trabant"])


def test_ramp_ends_at_the_first_speed(fs):
    for v0 in (0.0, 0.04, 7.3, 29.9):
        r = fs.ramp_speeds(v0, 0.1)
        assert r[0] == 0.0 and r[-1] == pytest.approx(v0) and len(r) >= 2
        assert np.diff(r).max() <= fs.RAMP_ACCEL * 0.1 + 1e-12  # never faster than the ramp's acceleration


@pytest.mark.parametrize("vehicle", [CONV, BEV])
def test_ramp_cancels_a_cruise_is_additive(fs, vehicle):
    """The ramp's energy is removed exactly: 120 s of cruise cost twice 60 s (conventional, electric)."""
    for speed in (8.0, 20.0):
        e60 = fs.event_energy(vehicle, np.full(601, speed), 0.1)["energy_mj"]
        e120 = fs.event_energy(vehicle, np.full(1201, speed), 0.1)["energy_mj"]
        assert e60 > 0 and e120 == pytest.approx(2 * e60, rel=1e-6)


def test_hybrid_counts_the_battery(fs):
    """A hybrid's energy is its fuel plus its battery's net at the charge factor; over a cruise it is
    near additive (its engine's on/off phases do not fall at the same place in 60 s and 120 s)."""
    f = fs.charge_factor(HEV)
    assert f is not None and 2.0 < f < 5.0 and fs.charge_factor(CONV) is None and fs.charge_factor(BEV) is None
    e = fs.event_energy(HEV, 12 + 3 * np.sin(np.arange(400) * 0.1 / 4), 0.1)
    assert e["energy_mj"] == pytest.approx(e["fuel_mj"] + f * e["battery_mj"])
    e60 = fs.event_energy(HEV, np.full(601, 15.0), 0.1)["energy_mj"]
    e120 = fs.event_energy(HEV, np.full(1201, 15.0), 0.1)["energy_mj"]
    assert e120 == pytest.approx(2 * e60, rel=0.05)


def test_an_electric_car_recovers_braking(fs):
    """Braking from 15 m/s to a stop returns energy to the electric car's battery (an event that ends
    slower than it began can cost it less than nothing: the kinetic energy the ramp gave it comes
    back), where the conventional car's braking still burns fuel."""
    brake = np.concatenate([np.full(100, 15.0), np.linspace(15.0, 0.0, 76)])
    for vehicle, sign in ((BEV, -1), (CONV, 1)):
        phase = (
            fs.event_energy(vehicle, brake, 0.1)["energy_mj"] - fs.event_energy(vehicle, brake[:101], 0.1)["energy_mj"]
        )
        assert sign * phase > 0, vehicle


def test_trace_misses_are_counted(fs):
    """A recorded acceleration no car makes (0 to 30 m/s in 2 s) is a counted trace miss."""
    assert fs.event_energy(CONV, np.linspace(0.0, 30.0, 21), 0.1)["miss_steps"] > 0
    assert fs.event_energy(CONV, np.full(50, 10.0), 0.1)["miss_steps"] == 0


@pytest.mark.slow
def test_evaluate_fastsim_table(fs, tmp_path):
    from conftest import run_app

    names = ["vt_micro", f"fastsim:{CONV}", f"fastsim:{HEV}", f"fastsim:{BEV}"]
    assert (
        run_app("evaluate.py", "data.n_events=20", f"fuel_models=[{','.join(names)}]", f"hydra.run.dir={tmp_path}") == 0
    )
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["fuel_models"] == names
    for row in ("human", "idm"):
        for n in names[1:]:
            d = m["models"][row]["fuel_models"][n]
            assert d["energy_total_mj"] > 0 and d["trace_miss_steps"] >= d["trace_miss_events"] >= 0
            assert d["failed_events"] >= 0
            assert d["amount_unit"] == ("kWh" if n.endswith("thrml") else "L")
        assert m["models"][row]["fuel_models"]["fastsim:" + BEV]["battery_total_mj"] == pytest.approx(
            m["models"][row]["fuel_models"]["fastsim:" + BEV]["energy_total_mj"]
        )
    assert m["models"]["human"]["fuel_models"][f"fastsim:{CONV}"]["saving_vs_human_pct"] == 0.0
    table = (tmp_path / "table.md").read_text()
    assert "FASTSim 2022 Tesla Model 3 RWD" in table and "kWh/100 km" in table and "FASTSim trace misses" in table


def test_an_event_fastsim_cannot_simulate_is_counted(fs):
    """A braking from 30 m/s to rest in 2.5 s asks the Leaf's motor for more charging power than it has
    (FASTSim stops there): that event is NaN and counted as failed, the next one is simulated."""
    hard = np.concatenate([np.full(20, 30.0), np.linspace(30.0, 0.0, 26)])
    out = fs.energies("2016 Nissan Leaf 30 kWh thrml", [hard, np.full(50, 10.0)], 0.1)
    assert out["failed"].tolist() == [1.0, 0.0]
    assert np.isnan(out["energy_mj"][0]) and out["energy_mj"][1] > 0
