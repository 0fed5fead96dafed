"""Beyond I-80: the observation as config, training mixtures, seed ranges, the generalization report."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from eco_torchrl.data.mixture import build_mixture, stress_component
from eco_torchrl.env import CarFollowingEnv, human_policy
from eco_torchrl.env.rollout import replay_env_cfg
from eco_torchrl.params import SEED_RANGES, EnvConfig, MixtureComponent
from eco_torchrl.physics.observation import ObsSpec, check_obs

ALL_FEATURES = ["v", "gap", "rel", "accel", "lead_accel", "lead_speed_past", "lead_preview"]


def _numpy_observation(arr: np.ndarray, t: int, past: int, dt: float, ahead: list) -> list[float]:
    """The observation at step t of one event array [L, 4] = (gap, v, rel, v_lead), computed here from the
    definitions: the human's last acceleration (the first one at t = 0), the leader's backward difference,
    its past speeds clamped at the start, its speeds ``ahead`` steps on less its speed now, the last
    recorded one held past the event's end."""
    gap, v, rel, vl = (arr[:, k] for k in range(4))
    acc = np.diff(v) / dt
    a_prev = acc[0] if t == 0 else acc[t - 1]
    lead_acc = 0.0 if t == 0 else (vl[t] - vl[t - 1]) / dt
    pv = [vl[min(t + k, len(vl) - 1)] - vl[t] for k in ahead]
    return [v[t], gap[t], rel[t], a_prev, lead_acc] + [vl[max(t - j, 0)] for j in range(1, past + 1)] + pv


def test_every_observation_feature_matches_an_independent_computation(synthetic_events):
    es = synthetic_events.subset(range(6))
    past, dt, ahead = 3, 0.1, [5, 10, 15, 20]  # a preview of 2 s at 4 points, 0.5 s apart
    cfg = dataclasses.replace(
        replay_env_cfg(EnvConfig()), obs=ALL_FEATURES, obs_past=past, preview_s=2.0, preview_points=4
    )
    env = CarFollowingEnv(es, None, cfg, batch_size=len(es), mode="eval", record=True)
    assert env.obs_dim == ObsSpec.of(cfg).width == 5 + past + len(ahead)
    assert ObsSpec.of(cfg).preview_steps(dt) == ahead
    policy = human_policy(es, dt)
    td = env.reset()
    arrays = es.arrays()
    checked = 0
    while not env.all_done:
        obs, ev, t, active = td["observation"], td["event"], td["t"], env.active.clone()
        for b in range(len(es)):
            if active[b]:
                want = _numpy_observation(arrays[int(ev[b])], int(t[b]), past, dt, ahead)
                assert obs[b].tolist() == pytest.approx(want, abs=2e-3), (
                    int(ev[b]),
                    int(t[b]),
                )  # float32 obs vs a float64 numpy reference: 2^-24 x 100 m x a few steps
                checked += 1
        td = policy(td)
        _, td = env.step_and_maybe_reset(td)
    assert checked >= int(es.length.sum()) - len(es)


def test_the_default_observation_is_the_base_state(synthetic_events):
    env = CarFollowingEnv(synthetic_events.subset(range(4)), batch_size=4, mode="eval")
    td = env.reset()
    assert torch.equal(td["observation"], td["state"]) and env.obs_dim == 3


@pytest.mark.parametrize(
    "obs,past,why",
    [
        (["gap", "v", "rel"], 0, "must start with"),
        (["v", "gap", "rel", "brake"], 0, "unknown feature"),
        (["v", "gap", "rel", "accel", "accel"], 0, "twice"),
        (["v", "gap", "rel", "lead_speed_past"], 0, "obs_past"),
        (["v", "gap", "rel", "lead_preview"], 0, "preview_points"),
    ],
)
def test_a_bad_observation_is_refused(obs, past, why):
    with pytest.raises(ValueError, match=why):
        check_obs(obs, past)


def test_the_mixture_draws_each_component_with_its_weight(synthetic_events):
    train = synthetic_events.subset(range(50))
    comps = [
        MixtureComponent(kind="data", weight=0.6),
        MixtureComponent(kind="stress", weight=0.3, n=4, families=["stop_and_go", "cut_in"], max_s=20),
        MixtureComponent(kind="synthetic", weight=0.1, n=30, seed=2001),
    ]
    mix = build_mixture(comps, train, 0.1, -8.0)
    assert len(mix.events) == 50 + 8 + 30 and mix.weights.sum().item() == pytest.approx(1.0)
    env = CarFollowingEnv(mix.events, batch_size=256, mode="train", seed=3, weights=mix.weights)
    counts = torch.zeros(3)
    for _ in range(40):
        td = env.reset()
        counts += torch.bincount(mix.component[td["event"]], minlength=3)
    n = counts.sum()
    for i, w in enumerate((0.6, 0.3, 0.1)):
        assert abs(counts[i] / n - w) < 4 * (w * (1 - w) / n) ** 0.5, (i, counts)
    # within a component every event is as likely as any other
    w_data = mix.weights[mix.component == 0]
    assert torch.allclose(w_data, w_data[0].expand_as(w_data))


def test_training_validation_and_evaluation_seeds_never_overlap():
    (e_lo, e_hi), (v_lo, v_hi), (t_lo, _) = (SEED_RANGES[k] for k in ("evaluation", "validation", "training"))
    assert e_hi <= v_lo and v_hi <= t_lo
    from eco_torchrl.apps.config import compose, load

    for override, why in (
        ("data.mixture=[{kind: stress, seed: 0}]", "training seeds"),
        ("data.mixture=[{kind: synthetic, seed: 1000}]", "training seeds"),
        ("generalization_suite.seed=2000", "evaluation seeds"),
    ):
        with pytest.raises(ValueError, match=why):
            load(compose("config", [override]))
    load(compose("config", ["generalization_suite.seed=1000"]))  # a validation-seed suite compares variants
    # the scenarios themselves: the training component's share none with the suite's or validation's
    from eco_torchrl.data.loaders import event_key
    from eco_torchrl.stress.suite import family_events

    train = stress_component(MixtureComponent(kind="stress", n=50, seed=t_lo, max_s=1e9), 0.1, -8.0)
    keys = {event_key(a) for a in train.arrays()}
    for seed in (0, 1, v_lo):
        for fam in MixtureComponent().families:
            assert not keys & {event_key(a) for a in family_events(fam, 50, seed, EnvConfig()).arrays()}


@pytest.mark.parametrize(
    "override,why",
    [
        ("val_stress.seed=3", "validation seed"),
        ("data.mixture=[{kind: stress, seed: 5}]", "training seeds"),
        ("env.obs=[v,rel,gap]", "must start with"),
        ("reward.w_brake=-1", "w_brake"),
    ],
)
def test_the_config_refuses_a_seed_or_feature_out_of_place(override, why):
    from eco_torchrl.apps.config import ConfigError, compose, validate

    with pytest.raises(ConfigError, match=why):
        validate(compose("config", [override]))


def test_the_comfort_term_costs_only_braking_below_the_bound():
    from eco_torchrl.physics.indicators import f_brake

    a = torch.tensor([1.0, -1.0, -2.0, -3.0, -8.0])
    assert f_brake(a, -2.0).tolist() == [0.0, 0.0, 0.0, -1.0, -36.0]


def test_the_generalization_block_compares_with_idm_and_checks_the_goals():
    from eco_torchrl.params import GeneralizationConfig
    from eco_torchrl.stress.generalization import block, compare

    base = {"fuel_per_km_ml": 100.0, "emergency_brake_frac": 0.002, "avoidable_collisions": 0}
    rows = {
        "idm": {"a": dict(base), "b": dict(base)},
        "p": {
            "a": {**base, "fuel_per_km_ml": 101.0, "emergency_brake_frac": 0.0029},
            "b": {**base, "fuel_per_km_ml": 103.0},
        },
    }
    rows = {m: {s: {k: r.get(k) for k in r} for s, r in by.items()} for m, by in rows.items()}
    c = compare(rows)
    assert c["p"]["a"]["fuel_per_km_vs_idm"] == pytest.approx(1.01) and c["p"]["a"]["meets_goals"]
    assert not c["p"]["b"]["meets_goals"] and c["idm"]["a"]["meets_goals"] is None
    assert block(c, GeneralizationConfig(), True)["meets_goals"] == {"p": False}


def test_evaluate_generalization_needs_a_checkpoint_before_anything_runs(tmp_path, capsys):
    from conftest import run_app

    assert run_app("evaluate.py", "generalization=true", f"hydra.run.dir={tmp_path}") == 2
    assert "generalization=true needs checkpoint" in capsys.readouterr().err
    assert not (tmp_path / "metrics.json").exists()


def _energy_events(amount, km, ok, unit="MJ"):
    t = lambda x: torch.tensor(x, dtype=torch.float64)  # noqa: E731
    return {"amount": t(amount), "km": t(km), "ok": torch.tensor(ok), "unit": unit}


def test_the_energy_columns_compare_over_the_events_both_could_simulate():
    """A row's energy per km is over the events its model simulated; its ratio to IDM's over the events
    both simulated (an event FASTSim failed for one car is left out of both); the per-event arrays never
    reach the block."""
    import json

    from eco_torchrl.params import GeneralizationConfig
    from eco_torchrl.stress.generalization import ENERGY_EVENTS, block, compare, markdown

    base = {"fuel_per_km_ml": 100.0, "emergency_brake_frac": 0.0, "avoidable_collisions": 0}
    idm = _energy_events([2.0, 3.0, 40.0], [1.0, 1.0, 1.0], [True, True, True])
    pol = _energy_events([1.0, 3.0, 0.0], [1.0, 2.0, 1.0], [True, True, False])
    c = compare(
        {
            "idm": {"s": {**base, ENERGY_EVENTS: {"vt_micro": idm}}},
            "p": {"s": {**base, ENERGY_EVENTS: {"vt_micro": pol}}},
        }
    )
    r = c["p"]["s"]
    assert ENERGY_EVENTS not in r and ENERGY_EVENTS not in c["idm"]["s"]
    assert r["energy_per_km"]["vt_micro"] == pytest.approx(4.0 / 3.0)  # its two simulated events
    assert c["idm"]["s"]["energy_per_km"]["vt_micro"] == pytest.approx(45.0 / 3.0)
    assert r["energy_per_km_vs_idm"]["vt_micro"] == pytest.approx((4.0 / 3.0) / (5.0 / 2.0))  # the first two events
    assert r["energy_failed_events"] == {"vt_micro": 1} and r["energy_unit"] == {"vt_micro": "MJ/km"}
    json.dumps(c)  # (metrics.json)
    table = markdown(block(c, GeneralizationConfig(energy_models=["vt_micro"]), True))
    assert "| s | p | 0.533 (1 failed) |" in table


def test_per_event_energy_against_the_definitions():
    """Fuel models: the grams of the steps t = 0..L-2; a power model: its energy net of the kinetic energy
    gained, valued at what the car recovers (a cruise: the energy itself; a stop from speed: the energy
    plus the start's kinetic energy at the recovery rate), recomputed here from store_power."""
    pytest.importorskip("fastsim", reason="FASTSim not installed: pip install -e '.[fastsim]' (its vehicle files)")
    from eco_torchrl.evaluation.fuel import per_event_energy
    from eco_torchrl.physics.fuel import vt_micro_fuel_rate
    from eco_torchrl.physics.fuel_models import PETROL_DENSITY_G_PER_L
    from eco_torchrl.physics.vehicle_energy import recovery, store_power, vehicle_params

    tesla = "2022 Tesla Model 3 RWD thrml"
    T, dt = 120, 0.1
    cruise = torch.full((T,), 15.0, dtype=torch.float64)
    stop = (15.0 - 1.5 * dt * torch.arange(T, dtype=torch.float64)).clamp_min(0.0)
    v = torch.stack([cruise, stop])
    acc = torch.cat([(v[:, 1:] - v[:, :-1]) / dt, torch.zeros(2, 1, dtype=torch.float64)], 1)
    traj = {"v": v, "accel": acc, "gap": torch.full_like(v, 20.0), "length": torch.tensor([T, T])}
    out = per_event_energy(traj, ["vt_micro", f"power:{tesla}"], EnvConfig())
    fuel_ml = vt_micro_fuel_rate(v[:, :-1], acc[:, :-1], -1.5, 3.0).sum(1) * dt
    assert out["vt_micro"]["amount"].tolist() == pytest.approx((fuel_ml * PETROL_DENSITY_G_PER_L / 1000).tolist())
    p = vehicle_params(tesla)
    e = store_power(v[:, :-1], v[:, 1:], dt, p)["energy"].sum(1) * dt / 1e6
    ke0 = 0.5 * (p.mass_kg + p.wheel_mass_kg) * 15.0**2 / 1e6
    got = out[f"power:{tesla}"]
    assert float(e[1]) < float(e[0])  # braking to rest charges the battery
    assert got["amount"].tolist() == pytest.approx([float(e[0]), float(e[1]) + recovery(p) * ke0])
    dist = [15.0 * dt * (T - 1), float(((stop[1:] + stop[:-1]) / 2).sum() * dt)]
    assert (got["km"] * 1000).tolist() == pytest.approx(dist)
    assert got["ok"].all() and got["unit"] == "MJ" and out["vt_micro"]["unit"] == "g"


def test_a_bad_energy_model_is_refused_before_anything_runs(tmp_path, capsys):
    """An unknown name by the config check; a duplicate (or a model whose tool is missing) by the app's
    check before the evaluation starts: one line, exit 2, nothing written."""
    from conftest import ROOT, run_app

    from eco_torchrl.apps.config import ConfigError, compose, validate

    with pytest.raises(ConfigError, match="generalization_suite.energy_models: .*nope"):
        validate(compose("config", ["generalization_suite.energy_models=[nope]"]))
    ckpt = ROOT / "eco_torchrl" / "pretrained" / "ecofollower.json"
    args = ["generalization=true", f"checkpoint={ckpt}", "generalization_suite.energy_models=[vt_micro,vt_micro]"]
    assert run_app("evaluate.py", *args, f"hydra.run.dir={tmp_path}") == 2
    assert "generalization_suite.energy_models: duplicate names" in capsys.readouterr().err
    assert not (tmp_path / "metrics.json").exists()


# ------------------------------------------------------------------ the sets in batches of similar length
def test_sets_share_an_env_batch_where_it_costs_less_and_each_gets_its_own_trajectories(synthetic_events):
    """env/rollout.py: drive_together (the generalization report's sets, validation's events and stress
    scenarios): a set joins the batch of shorter ones when the extra steps of their rows cost less than a
    step's fixed overhead over their own steps (data.events.stack pads each to its group's longest), and each
    set's trajectories are what driving it alone gives (its rows, its length; float32 to its last digits:
    the batch's vector kernels), behind the safety filter too (its flags)."""
    from eco_torchrl.data.events import stack
    from eco_torchrl.env.rollout import length_groups
    from eco_torchrl.params import SafetyParams
    from eco_torchrl.stress.generalization import drive_sets
    from eco_torchrl.stress.suite import Controller, family_events

    e = EnvConfig()
    sets = {
        "cut_in": family_events("cut_in", 4, 0, e),
        "ngsim-like": synthetic_events.subset(range(6)),
        "stop_and_go": family_events("stop_and_go", 3, 1, e),
    }
    T = {n: es.td["v"].shape[1] for n, es in sets.items()}
    assert length_groups(sets) == [sorted(sets, key=T.get)]  # a few rows: one batch whatever the lengths
    short, long_ = min(T, key=T.get), max(T, key=T.get)
    assert T[long_] > T[short]
    two = {short: sets[short], long_: sets[long_]}
    rows = len(sets[short])  # the rule's boundary: rows x (T - T') against overhead x T'
    edge = rows * (T[long_] - T[short]) / T[short]
    assert length_groups(two, overhead=edge * 1.01) == [[short, long_]]
    assert length_groups(two, overhead=edge * 0.99) == [[short], [long_]]
    assert length_groups(two, replicas=2, overhead=edge * 1.01) == [[short], [long_]]  # a population's rows
    merged, spans = stack(list(sets.values()))
    assert len(merged) == 13 and spans == [(0, 4), (4, 10), (10, 13)]
    assert merged.td["v"].shape[1] == max(T.values()) and torch.equal(
        merged.td["lead_jump"][:4, : T["cut_in"]], sets["cut_in"].td["lead_jump"]
    )
    assert merged.names[4:10] == sets["ngsim-like"].names and merged.td["event_id"].tolist() == list(range(13))
    short = sets["ngsim-like"].td  # padded with each event's last value (what a preview reads past the end)
    for k in ("v", "gap", "rel", "v_lead"):
        pad = merged.td[k][4:10, T["ngsim-like"] :]
        assert torch.equal(pad, short[k][:, -1:].expand_as(pad)), k
    idm = Controller("idm")
    for safety in (None, SafetyParams()):
        for name, es, traj in drive_sets(idm, sets, e, None, safety):
            alone = idm.trajectories(es, e, None, safety)
            assert traj.keys() == alone.keys() and torch.equal(traj["length"], alone["length"])
            for k, v in alone.items():
                assert v.shape == traj[k].shape, (name, k)
                assert torch.allclose(traj[k].double(), v.double(), rtol=1e-5, atol=1e-5), (name, k)


# ------------------------------------------------------------------ every family's ceiling (stress/ceiling.py)
def test_idm_and_a_population_in_one_batch_drive_each_as_they_drive_apart(synthetic_events):
    """``Controller.together`` (the generalization report: IDM beside a population's members, one env batch per
    set): every replica's trajectories are exactly what its controller drives alone, behind the filter too;
    IDM reads the raw state, so a policy observing more beside it changes nothing; policies that observe
    differently are refused."""
    from eco_torchrl.env.rollout import ReplicaPolicies, split_replicas
    from eco_torchrl.params import AgentConfig, SafetyParams
    from eco_torchrl.rl.builders import action_spec_of, make_actor, make_policy
    from eco_torchrl.stress.generalization import drive_sets
    from eco_torchrl.stress.suite import Controller, family_events

    e = EnvConfig()
    torch.manual_seed(0)
    past = ObsSpec(past=2)  # a policy observing its last two steps too: IDM beside it reads the state
    for obs in (ObsSpec(), past):
        actor = make_actor(AgentConfig(actor_hidden=[8, 8]), obs.width, action_spec_of(e), 2)
        pop = Controller("checkpoint", policy=make_policy(actor, obs=obs, members=2))
        idm = Controller("idm")
        sets = {"cut_in": family_events("cut_in", 4, 0, e), "ngsim-like": synthetic_events.subset(range(6))}
        both = Controller.together(idm, pop)
        assert both.replicas == 3 and both.policy.obs_spec == obs
        env_cfg = dataclasses.replace(e, **obs.env_fields())
        for safety in (None, SafetyParams()):
            apart = {n: t for n, _, t in drive_sets(idm, sets, e, None, safety)}
            members = {n: t for n, _, t in drive_sets(pop, sets, env_cfg, None, safety)}
            for name, _, traj in drive_sets(both, sets, e, None, safety):
                first, *rest = split_replicas(traj, 3)
                for got, ref in ((first, apart[name]), *zip(rest, split_replicas(members[name], 2))):
                    assert got.keys() == ref.keys()
                    for k in ref:  # (exactly: a collided event's steps after it are NaN in both)
                        torch.testing.assert_close(got[k], ref[k], rtol=0, atol=0, equal_nan=True, msg=name + k)
    plain = make_policy(make_actor(AgentConfig(actor_hidden=[8, 8]), 3, action_spec_of(e), 1), obs=ObsSpec())
    with pytest.raises(ValueError, match="observe different things"):
        ReplicaPolicies([(pop.policy, 2), (plain, 1)])  # (pop: the one observing its past)


def test_the_reference_driver_replaces_the_followers_record_and_its_distance_is_the_oracles_end_rule():
    from eco_torchrl.control.oracle.problem import human_distance
    from eco_torchrl.stress.ceiling import leader_trajectories, with_reference_driver
    from eco_torchrl.stress.suite import Controller, family_events

    e = EnvConfig()
    es = family_events("stop_and_go", 3, 0, e)
    ref = Controller("idm").trajectories(es, e, None, None)
    ref["length"] = ref["length"].clone()
    ref["length"][0] = 200  # a reference that ended early (a collision): speed 0 after its end
    out = with_reference_driver(es, ref)
    L, v = es.length, ref["v"].double().clone()
    v[0, 200:] = 0.0  # the car at rest from its last state on
    want = torch.stack([(0.05 * (v[i, : L[i] - 1] + v[i, 1 : L[i]])).sum() for i in range(3)])
    assert torch.allclose(human_distance(out, e.dt), want)
    assert torch.equal(out.td["v_lead"], es.td["v_lead"]) and torch.equal(out.length, es.length)
    lead = leader_trajectories(es, e.dt)
    assert torch.allclose(lead["accel"][0, 4], (es.td["v_lead"][0, 5] - es.td["v_lead"][0, 4]) / e.dt)


def test_a_familys_ceiling_beats_idm_at_idms_distance_and_shares_follow_their_definition():
    """The oracle on one stop-and-go scenario (IPOPT): within tolerance, no collision, at least IDM's distance
    (its end rule, to the replay's float32), less fuel per km than IDM; IDM's share is (F_lead - F_idm) /
    (F_lead - F_oracle); the report's rows get oracle_share by the same formula."""
    pytest.importorskip("casadi", reason="the ceilings need the oracle: pip install -e '.[oracle]' (casadi)")
    from eco_torchrl.control.oracle.problem import OracleParams
    from eco_torchrl.params import IDMParams, SafetyParams
    from eco_torchrl.stress import ceiling as ce
    from eco_torchrl.stress.generalization import CEILING_EVENTS, compare
    from eco_torchrl.stress.suite import Controller, family_events

    e = EnvConfig()
    es = family_events("stop_and_go", 1, 0, e)
    c = ce.family_ceiling(
        es, Controller("idm", idm=IDMParams()), e, None, SafetyParams(), OracleParams(compare_events=0)
    )
    row = ce.ceiling_row(c)
    assert row["within_tolerance"] == 1 and row["oracle_collisions"] == 0
    assert row["oracle_distance_vs_idm_pct"] >= -1e-3
    assert row["oracle_fuel_per_km_vs_idm"] < 1.0
    f_o, f_l, f_i = row["oracle_fuel_per_km_g"], row["leader_fuel_per_km_g"], row["idm_fuel_per_km_g"]
    assert row["idm_oracle_share"] == pytest.approx((f_l - f_i) / (f_l - f_o))
    fake = lambda f: {"amount": torch.tensor([f]), "km": torch.tensor([1.0])}  # noqa: E731
    base = {"fuel_per_km_ml": 1.0, "emergency_brake_frac": 0.0, "avoidable_collisions": 0}
    rows = {
        "idm": {"stop_and_go": {**base, CEILING_EVENTS: fake(f_i)}},
        "m": {"stop_and_go": {**base, CEILING_EVENTS: fake(f_o + 0.25 * (f_l - f_o))}},
    }
    out = compare(rows, ceilings={"stop_and_go": row})
    assert out["m"]["stop_and_go"]["oracle_share"] == pytest.approx(0.75)
    assert out["idm"]["stop_and_go"]["oracle_share"] == pytest.approx(row["idm_oracle_share"])
    assert CEILING_EVENTS not in out["m"]["stop_and_go"]


def test_a_ceiling_counts_only_the_scenarios_the_oracle_solved_and_every_share_is_over_them():
    """A scenario the solver did not finish within tolerance is no ceiling: the row's figures and every model's
    share are over the solved ones (a model's fuel on an unsolved scenario changes nothing); pooled, the
    families' solved indices follow their order."""
    import math

    from eco_torchrl.stress import ceiling as ce
    from eco_torchrl.stress.generalization import CEILING_EVENTS, compare

    per = lambda *f: {"amount": torch.tensor(f, dtype=torch.float64), "km": torch.ones(len(f), dtype=torch.float64)}  # noqa: E731
    entry = {"scenarios": 2, "distance_km": 2.0, "distance_lead_km": 2.0, "distance_gap_vs_leader_pct": 0.0,
             "emergency_brake_frac": 0.0, "collisions": 0, "avoidable_collisions": 0}  # fmt: skip
    c = {"entry": entry, "fuel": per(50.0, 70.0), "leader_fuel": per(100.0, 100.0), "idm_fuel": per(90.0, 80.0),
         "solved": [0, 2], "scenarios": 3, "solve_s": 1.0}  # fmt: skip
    row = ce.ceiling_row(c)
    assert row["scenarios"] == 3 and row["within_tolerance"] == 2 and row["solved"] == [0, 2]
    assert row["oracle_fuel_per_km_g"] == 60.0 and row["idm_oracle_share"] == pytest.approx((100 - 85) / (100 - 60))
    base = {"fuel_per_km_ml": 1.0, "emergency_brake_frac": 0.0, "avoidable_collisions": 0}
    for unsolved in (0.0, 1e6):  # the model's fuel on scenario 1 (unsolved) does not count
        rows = {"idm": {"f": dict(base)}, "m": {"f": {**base, CEILING_EVENTS: per(70.0, unsolved, 70.0)}}}
        assert compare(rows, ceilings={"f": row})["m"]["f"]["oracle_share"] == pytest.approx(0.75)
    c2 = {**c, "solved": [1], "scenarios": 2, "fuel": per(60.0), "leader_fuel": per(100.0), "idm_fuel": per(90.0)}
    assert ce.pooled([c, c2])["solved"] == [0, 2, 4]
    none = {**c, "solved": [], "fuel": per(), "leader_fuel": per(), "idm_fuel": per()}
    assert math.isnan(ce.ceiling_row(none)["idm_oracle_share"])


def test_the_preview_noise_is_a_seeded_forecast_error_of_the_documented_size(synthetic_events):
    """env.preview_noise: the actor's preview is the true one plus Gaussian noise of std noise x sqrt(look-ahead
    in s) per point (the MPC's rule), the same for the same env seed, other for another; every other column
    stays true."""
    from eco_torchrl.physics.observation import preview_noise_std

    es = synthetic_events.subset(range(40))
    base = dataclasses.replace(
        replay_env_cfg(EnvConfig()), obs=["v", "gap", "rel", "lead_preview"], preview_s=4.0, preview_points=4
    )
    noisy = dataclasses.replace(base, preview_noise=0.5)
    policy = human_policy(es, 0.1)

    def run(cfg, seed):
        env = CarFollowingEnv(es, None, cfg, batch_size=len(es), mode="eval", seed=seed)
        td, rows = env.reset(), []
        while not env.all_done:
            rows.append(td.select("observation").clone())
            td = env.step_and_maybe_reset(policy(td))[1]
        return torch.stack(rows)

    plain_cfg = dataclasses.replace(base, obs=["v", "gap", "rel"])
    truth, a, b, c = run(base, 3), run(noisy, 3), run(noisy, 3), run(noisy, 4)
    assert torch.equal(a["observation"], b["observation"]) and not torch.equal(a["observation"], c["observation"])
    assert torch.equal(a["observation"][..., :3], truth["observation"][..., :3])
    err = (a["observation"][..., 3:] - truth["observation"][..., 3:]).reshape(-1, 4).double()
    want = preview_noise_std([10, 20, 30, 40], 0.1, 0.5)
    assert torch.allclose(err.std(0), want, rtol=0.05) and err.mean(0).abs().max() < 0.05
    assert torch.equal(run(plain_cfg, 3)["observation"], truth["observation"][..., :3])


def _preview_errors(es, cfg, seed, replicas=1, seeds=None):
    """[steps, slots, K] the actor's preview minus the true one at every step of an eval pass, and the
    slots' step counters [steps, slots] (a replica env's slots are replica-major)."""
    truth_cfg = dataclasses.replace(cfg, preview_noise=0.0)
    out = []
    for c in (cfg, truth_cfg):
        env = CarFollowingEnv(es, None, c, batch_size=len(es), mode="eval", seed=seed, replicas=replicas)
        if seeds is not None:
            env.set_replica_seeds(seeds)
        td, rows, ts = env.reset(), [], []
        policy = human_policy(es, 0.1)
        while not env.all_done:
            rows.append(td["observation"][..., 3:].clone())
            ts.append(td["t"].reshape(-1).clone())
            td = env.step_and_maybe_reset(policy(td))[1]
        out.append((torch.stack(rows), torch.stack(ts)))
    return (out[0][0] - out[1][0]).double(), out[0][1]


@pytest.mark.parametrize("corr_s", [0.0, 2.0])
def test_the_preview_noise_correlation_time_makes_it_an_ar1_process(synthetic_events, corr_s):
    """env.preview_noise_corr_s: from one step to the next each point's error keeps exp(-dt/corr_s) of its
    standardised value (lag-k autocorrelation rho^k, measured over the steps of the same episode), with the
    documented std at every look-ahead; 0: independent from step to step."""
    from eco_torchrl.physics.observation import preview_noise_std

    es = synthetic_events.subset(range(60))
    cfg = dataclasses.replace(
        replay_env_cfg(EnvConfig()), obs=["v", "gap", "rel", "lead_preview"], preview_s=2.0, preview_points=2,
        preview_noise=0.5, preview_noise_corr_s=corr_s,
    )  # fmt: skip
    err, t = _preview_errors(es, cfg, 5)
    z = err / preview_noise_std([10, 20], 0.1, 0.5)
    rho = math.exp(-0.1 / corr_s) if corr_s else 0.0
    for k in (1, 5):
        same = (t[k:] == t[:-k] + k).unsqueeze(-1).expand_as(z[k:])  # the same episode k steps apart
        a, b = z[k:][same], z[:-k][same]
        r = float(((a - a.mean()) * (b - b.mean())).mean() / (a.std() * b.std()))
        assert abs(r - rho**k) < 0.03, (k, r, rho**k)
    assert torch.allclose(z.reshape(-1, 2).std(0), torch.ones(2, dtype=torch.float64), atol=0.05)


def test_each_replica_draws_its_own_preview_noise_as_its_lone_run(synthetic_events):
    """A population's env (replicas, one seed each) gives every replica the forecast errors its lone run with
    that seed gets: a member's noisy preview is its own run's to the digit."""
    es = synthetic_events.subset(range(12))
    cfg = dataclasses.replace(
        replay_env_cfg(EnvConfig()), obs=["v", "gap", "rel", "lead_preview"], preview_s=2.0, preview_points=2,
        preview_noise=0.5, preview_noise_corr_s=1.0,
    )  # fmt: skip
    both, _ = _preview_errors(es, cfg, 0, replicas=2, seeds=[3, 4])
    for r, seed in enumerate((3, 4)):
        alone, _ = _preview_errors(es, cfg, seed)
        n = min(len(alone), len(both))
        assert torch.equal(both[:n, r * len(es) : (r + 1) * len(es)], alone[:n])


@pytest.mark.parametrize("corr_s", [0.0, 1.5])
def test_a_checkpoints_rng_state_carries_the_preview_noise_so_a_resumed_run_draws_the_same_errors(
    synthetic_events, corr_s
):
    """rl.checkpoint.rng_state holds the forecast error's generator: put back with the env's episodes in
    flight, the next steps see the same noisy previews as without the interruption (a checkpoint without
    it, as written before, still loads)."""
    from eco_torchrl.rl.checkpoint import rng_state, set_rng_state

    es = synthetic_events.subset(range(8))
    cfg = dataclasses.replace(
        replay_env_cfg(EnvConfig()),
        obs=["v", "gap", "rel", "lead_preview"],
        preview_s=2.0,
        preview_points=4,
        preview_noise=0.5,
        preview_noise_corr_s=corr_s,
    )
    env = CarFollowingEnv(es, None, cfg, batch_size=len(es), mode="eval", seed=0)
    policy = human_policy(es, 0.1)
    td = env.reset()
    for _ in range(3):
        td = env.step_and_maybe_reset(policy(td))[1]
    saved, dyn, carried = rng_state(env), env.dynamic_state(), td.clone()

    def next_obs(t):
        rows = []
        for _ in range(3):
            t = env.step_and_maybe_reset(policy(t))[1]
            rows.append(t["observation"].clone())
        return torch.stack(rows)

    first = next_obs(td)
    env.set_dynamic_state(dyn)
    set_rng_state(saved, env)
    assert torch.equal(next_obs(carried.clone()), first)
    env.set_dynamic_state(dyn)
    set_rng_state({k: v for k, v in saved.items() if k != "preview_noise"}, env)  # an older checkpoint
    assert not torch.equal(next_obs(carried.clone()), first)  # its run's forecast errors are drawn afresh
