"""The fuel-optimal oracle: optimality on a brute-force grid, its constraints, monotonicity in them,
the two solvers, and the apps (python -m eco_torchrl.oracle, evaluate.py oracle=<dir>)."""

import json

import numpy as np
import pytest
import torch

pytest.importorskip("casadi", reason="the oracle needs casadi (pip install -e '.[oracle]')")

from omegaconf import OmegaConf  # noqa: E402

from eco_torchrl.apps.config import compose, load  # noqa: E402
from eco_torchrl.control.oracle import trajectories as tj  # noqa: E402
from eco_torchrl.control.oracle.casadi_solver import rollout, solve_event  # noqa: E402
from eco_torchrl.control.oracle.problem import (  # noqa: E402
    OracleParams,
    Rules,
    check_trajectories,
    event_problems,
    exact_fuel_ml,
    non_monotone_region,
)
from eco_torchrl.control.oracle.solve import HARD, solve  # noqa: E402
from eco_torchrl.data.events import from_arrays  # noqa: E402
from eco_torchrl.params import SafetyParams  # noqa: E402
from eco_torchrl.physics import vt_micro_fuel_rate  # noqa: E402

ENV = OmegaConf.create(
    {
        "dt": 0.1,
        "a_min": -2.0,
        "a_max": 2.0,
        "a_emergency": -8.0,
        "v_min": 0.01,
        "gap_update": "trapezoid",
        "fuel_a_min": -1.5,
        "fuel_a_max": 3.0,
        "eval_batch": 64,
    }
)
SAFETY = OmegaConf.create({k: getattr(SafetyParams(), k) for k in ("leader_decel", "reaction_time", "standstill_gap")})


def event(v_lead, v, gap0, dt=0.1):
    """A (T, 4) event [gap, v, rel, v_lead] under the data's convention gap' = gap + dt rel'."""
    v_lead, v = np.asarray(v_lead, float), np.asarray(v, float)
    rel = v_lead - v
    gap = gap0 + np.concatenate([[0.0], np.cumsum(dt * rel[1:])])
    return np.stack([gap, v, rel, v_lead], 1)


def events(*arrs):
    return from_arrays(list(arrs), [f"hand[{i}]" for i in range(len(arrs))], "hand-made")


def rules(**kw):
    return Rules.from_cfg(ENV, SAFETY, OracleParams(n_jobs=1, **kw))


def brute_force(pb, r: Rules, grid: np.ndarray):
    """Every acceleration sequence on ``grid``: the lowest exact fuel among those meeting every rule."""
    n = pb.L - 1
    A = torch.cartesian_prod(*[torch.as_tensor(grid)] * n).double()
    dt = r.dt
    v = torch.cat([torch.full((len(A), 1), pb.v0), pb.v0 + dt * torch.cumsum(A, 1)], 1)
    vl = torch.as_tensor(pb.v_lead)
    dg = r.gap_step(v[:, :-1], vl[:-1] - v[:, :-1], A, vl[1:]) + torch.as_tensor(pb.jump[1:])
    gap = pb.gap0 + torch.cat([torch.zeros(len(A), 1), torch.cumsum(dg, 1)], 1)
    dist = (0.5 * dt * (v[:, :-1] + v[:, 1:])).sum(1)
    ok = ((A[:, 1:] - A[:, :-1]).abs() <= r.p.jerk_max * dt + 1e-9).all(1)
    ok &= (v[:, 1:] >= r.v_min).all(1) & (gap[:, 1:] >= r.required_gap(v[:, 1:], vl[1:])).all(1)
    ok &= dist >= pb.end_dist - 1e-9
    fuel = (vt_micro_fuel_rate(v[:, :-1], A, r.fuel_a_min, r.fuel_a_max)).sum(1) * dt
    fuel[~ok] = float("inf")
    i = int(fuel.argmin())
    return float(fuel[i]), A[i].numpy()


@pytest.mark.parametrize("gap_rule,gap0", [("safety", 7.4), ("headway", 6.6)])
def test_oracle_matches_brute_force_grid(gap_rule, gap0):
    # 4 states, 3 accelerations on a 0.02 m/s^2 grid over [-2, 0.4] (121^3 = 1.8M sequences): a
    # slowing lead close ahead, so that the gap rule binds at the end
    es = events(event([10.0, 9.7, 9.4, 9.1], [11.0, 10.85, 10.7, 10.55], gap0))
    r = rules(gap_rule=gap_rule, h_min=0.4, s0=2.0, jerk_max=6.0)
    pb = event_problems(es, r)[0]
    res = solve_event(pb, r)
    assert res["converged"] and res["relaxed_max_m"] < 1e-6
    best, a_best = brute_force(pb, r, np.round(np.arange(-2.0, 0.4001, 0.02), 10))
    assert np.isfinite(best)
    v, g = rollout(pb, res["accel"], r)
    assert float((g[1:] - r.required_gap(v[1:], pb.v_lead[1:])).min()) < 1e-3  # the rule is active
    f = exact_fuel_ml(v, res["accel"], r)
    # the same optimum: within 0.1 % either way (grid step 0.02; the NLP's smooth fuel model)
    assert abs(f / best - 1) < 1e-3, (f, best, res["accel"], a_best)


def _replayed(es, r, solver="ipopt"):
    sol = solve(es, r, solver, 1, None, log=None)
    traj = tj.replay(es, sol["accel"], ENV)
    return sol, traj, check_trajectories(traj, sol["accel"], es, r)


def test_oracle_meets_its_constraints_and_reports_relaxation():
    t = np.arange(150) * 0.1
    lead = 9 + 2 * np.sin(t / 2.0)  # stop-and-go-ish lead
    human = np.concatenate([np.full(10, lead[0]), lead[:-10]])  # the lead's speed 1 s later
    ok = event(lead, human, 20.0)
    tight = event(lead[:60], human[:60], 0.5)  # starts 0.5 m behind: breaks the rule
    es = events(ok, tight)
    r = rules()
    sol, traj, chk = _replayed(es, r)
    assert bool(sol["converged"].all())
    for k in HARD:
        assert float(chk[k].max()) <= r.p.check_tol, (k, chk[k])
    assert float(chk["gap_rule_m"][0]) <= r.p.check_tol  # feasible event: never relaxed
    assert float(chk["gap_rule_m"][1]) > 1.0 and float(sol["relaxed_max_m"][1]) > 1.0  # reported, not hidden
    assert float(traj["gap"][1, 1 : int(es.length[1])].min()) > 0  # and still no collision


def _fuel(es, r):
    return float(sum(solve_event(pb, r)["objective_fuel_ml"] for pb in event_problems(es, r)))


def test_tightening_a_constraint_never_lowers_fuel():
    t = np.arange(80) * 0.1
    lead = 10 + 1.5 * np.sin(t / 1.5)
    es = events(event(lead, np.full(80, 10.0), 14.0))
    base = dict(gap_rule="headway", s0=2.0)
    f_h = [_fuel(es, rules(h_min=h, **base)) for h in (0.8, 1.0, 1.2)]
    f_j = [_fuel(es, rules(h_min=1.0, jerk_max=j, **base)) for j in (4.0, 1.0, 0.3)]
    assert f_h[0] <= f_h[1] + 1e-6 <= f_h[2] + 2e-6, f_h
    assert f_j[0] <= f_j[1] + 1e-6 <= f_j[2] + 2e-6, f_j
    assert f_h[2] > f_h[0] and f_j[2] > f_j[0]  # the knobs act on this event
    # safety rule: a longer response time is a tighter rule
    f_r = []
    for tau in (0.1, 0.6):
        s = OmegaConf.merge(SAFETY, {"reaction_time": tau})
        f_r.append(_fuel(es, Rules.from_cfg(ENV, s, OracleParams(n_jobs=1))))
    assert f_r[0] <= f_r[1] + 1e-6, f_r


def test_torch_solver_feasible_and_not_below_ipopt():
    t = np.arange(60) * 0.1
    lead = 9 + 1.5 * np.sin(t / 1.0)
    es = events(event(lead, np.full(60, 9.0), 15.0), event(lead[:50] + 1, np.full(50, 9.5), 25.0))
    r = rules(torch_outer=3, torch_inner=60)
    _, tr_i, _ = _replayed(es, r, "ipopt")
    sol_t, tr_t, chk_t = _replayed(es, r, "torch")
    from eco_torchrl.control.oracle.solve import event_fuel_ml

    fi, ft = event_fuel_ml(tr_i, r), event_fuel_ml(tr_t, r)
    print("torch vs ipopt fuel", (ft / fi).tolist())
    assert bool((ft >= fi * (1 - 1e-3)).all()), (fi, ft)  # IPOPT finds the lower fuel
    assert bool((ft <= fi * 1.15).all()), (fi, ft)  # and the batched solver comes near it
    for k in HARD:
        assert float(chk_t[k].max()) <= 0.05, (k, chk_t[k])


def test_vt_micro_is_not_monotone_on_the_clip_range():
    # the reason the solvers clip with a softplus instead of the u >= a relaxation
    reg = non_monotone_region(-1.5, 2.0, 4.0, 25.0)
    assert reg["decreasing_up_to_a"] is not None and -1.4 < reg["decreasing_up_to_a"] < -1.0
    assert reg["decreasing_from_a"] is None  # increasing for a > 0 at I-80 speeds


def _files(tmp_path, n=10, T=60, seed=0):
    """n small hand-made events in a .npy file (data=files): a wavy lead, a human 1 s behind it."""
    rng = np.random.default_rng(seed)
    arrs = []
    for _ in range(n):
        t = np.arange(T) * 0.1
        lead = 8 + rng.uniform(0.5, 2) * np.sin(t / rng.uniform(0.8, 2.0) + rng.uniform(0, 3))
        human = np.concatenate([np.full(10, lead[0]), lead[:-10]])
        arrs.append(event(lead, human, rng.uniform(12, 25)))
    f = tmp_path / f"events{n}.npy"
    a = np.empty(n, dtype=object)
    a[:] = arrs
    np.save(f, a, allow_pickle=True)
    return ["data=files", f"data.files=[{f}]"]


def test_oracle_app_and_evaluate_row(tmp_path, capsys):
    from eco_torchrl.apps.config import compose
    from eco_torchrl.apps.evaluate import compare_models
    from eco_torchrl.apps.oracle import run
    from eco_torchrl.data import build_splits

    data = _files(tmp_path)
    od = tmp_path / "oracle"
    cfg = compose(
        "oracle", [*data, "oracle.n_jobs=1", "oracle.compare_events=1", "oracle.torch_outer=2", "oracle.torch_inner=30"]
    )
    m = run(cfg, od)
    assert set(m["models"]) == {"human", "idm", "oracle"} and "converged" in capsys.readouterr().out
    assert json.loads((od / "metrics.json").read_text())["models"] == json.loads(json.dumps(m["models"]))
    o = m["oracle"]
    assert o["n_events"] == m["n_events"] == 3 and len(o["per_event"]) == 3 and o["n_converged"] == 3
    assert o["events_hard_violated"] == 0 and o["solver_check"]["events"] == 1
    assert m["models"]["oracle"]["fuel_saving_share_of_oracle"] == 1.0
    assert m["models"]["oracle"]["fuel_saving_vs_human_pct"] > m["models"]["idm"]["fuel_saving_vs_human_pct"]
    d = torch.load(od / tj.FILE, weights_only=True)
    assert d["accel"].shape[0] == 3 and d["names"] == build_splits(cfg.data).test.names
    # resume: a second run on the same run dir reuses every per-event IPOPT result
    run(compose("oracle", [*data, "oracle.n_jobs=1", "oracle.compare_events=0"]), od)
    assert "resuming: 3 of 3" in capsys.readouterr().out
    assert json.loads((od / "timing.json").read_text())["events_reused"] == 3
    # evaluate.py oracle=<dir>: the row replayed through the evaluation's own env, a share on every row
    ecfg = compose("evaluate", [*data, f"oracle={od}"])
    splits = build_splits(ecfg.data)
    e = compare_models(ecfg, splits, splits.test, ["human", "idm"], oracle=ecfg.oracle)
    assert e["models"]["oracle"]["fuel_total_l"] == pytest.approx(m["models"]["oracle"]["fuel_total_l"])
    idm = e["models"]["idm"]
    assert idm["fuel_saving_share_of_oracle"] == pytest.approx(
        idm["fuel_saving_vs_human_pct"] / e["models"]["oracle"]["fuel_saving_vs_human_pct"]
    )
    from eco_torchrl.evaluation.results import markdown_table

    assert "share of oracle saving" in markdown_table(e)
    # other events, or no oracle run there: one clear line, exit code 2
    for bad in ([*_files(tmp_path, n=12), f"oracle={od}"], [*data, f"oracle={tmp_path / 'nowhere'}"]):
        ecfg = compose("evaluate", bad)
        splits = build_splits(ecfg.data)
        with pytest.raises(SystemExit) as ex:
            compare_models(ecfg, splits, splits.test, ["human"], oracle=ecfg.oracle)
        err = [ln for ln in capsys.readouterr().err.strip().splitlines() if not ln.startswith("[eco_torchrl] note:")]
        assert ex.value.code == 2 and len(err) == 1 and err[0].startswith("error: oracle: "), err


def test_oracle_app_bad_config(tmp_path, capsys):
    from eco_torchrl.apps.config import compose
    from eco_torchrl.apps.oracle import run

    with pytest.raises(SystemExit) as ex:
        run(compose("oracle", [*_files(tmp_path, n=4), "oracle.gap_rule=nope"]), tmp_path)
    assert ex.value.code == 2
    assert capsys.readouterr().err.strip() == "error: oracle.gap_rule: must be one of safety, headway, got 'nope'"


def _behind(v_first, length, k, driver, dt=0.1):
    """[N] exact VT-Micro fuel (mL) of ``k`` drivers behind first cars with speeds ``v_first`` [N, T], their
    distances [N, k] (m) and collisions [N]: ``simulate_behind``, the platoon block's own simulation."""
    from eco_torchrl.params import PlatoonParams
    from eco_torchrl.physics.metrics import step_masks
    from eco_torchrl.physics.platoon import simulate_behind

    b = simulate_behind(v_first, length, k, PlatoonParams(), driver, dt)
    _, step_m, _ = step_masks(length, v_first.shape[1])
    f = vt_micro_fuel_rate(b["v"], b["accel"], -1.5, 3.0) * step_m[:, None]
    dist = (0.5 * dt * (b["v"][..., :-1] + b["v"][..., 1:]) * step_m[:, None, :-1]).sum(-1)
    return f.sum((1, 2)) * dt, dist, b["collided"].any(1)


def test_string_oracle_saves_the_strings_fuel_and_keeps_the_rules():
    """The string's oracle (drivers behind in the NLP) against the car-alone optimum it starts from, both
    replayed exactly (the env for the car, ``simulate_behind`` for the drivers): the car keeps every hard
    rule, no driver collides or ends behind where it ends behind the recorded human, and the string burns
    no more than behind the alone plan wherever that plan keeps the drivers' end rule too (it is then a
    feasible point of the same NLP); a braking lead is where the drivers' fuel matters: there the
    string's plan is strictly better. With slow drivers (string-unstable IDM) the end rule binds."""
    from eco_torchrl.control.oracle.problem import Behind
    from eco_torchrl.params import IDMParams

    t = np.arange(200) * 0.1
    wave = 10 + 3 * np.sin(t / 1.5)
    stop = np.clip(14 - 2.5 * np.clip(t - 5, 0, 4), 4, None)  # a lead braking at 2.5 m/s^2 for 4 s
    leads = (wave, stop)
    es = events(*[event(lead, np.concatenate([np.full(10, lead[0]), lead[:-10]]), 25.0) for lead in leads])
    for driver in (IDMParams(), IDMParams(a=0.3, b=3.0)):
        r = Rules.from_cfg(ENV, SAFETY, OracleParams(n_jobs=1), Behind(3, driver, 8.0))
        sol = solve(es, r, "ipopt", 1, None, log=None)
        assert bool(sol["converged"].all()) and bool(sol["alone_converged"].all())
        _, base_dist, _ = _behind(es.td["v"].double(), es.length, 3, driver)
        fuel, keeps = {}, {}
        for name, plan in (("string", sol["accel"]), ("alone", sol["accel_alone"])):
            traj = tj.replay(es, plan, ENV)
            chk = check_trajectories(traj, plan, es, r)
            for k in HARD:
                assert float(chk[k].max()) <= r.p.check_tol, (name, k, chk[k])
            behind, dist, collided = _behind(traj["v"].double(), traj["length"], 3, driver)
            assert not bool(collided.any())
            keeps[name] = (dist >= base_dist - 1e-2).all(1)
            own = torch.tensor(
                [
                    exact_fuel_ml(traj["v"][i, :L].double().numpy(), traj["accel"][i, : L - 1].double().numpy(), r)
                    for i, L in enumerate(traj["length"].tolist())
                ],
                dtype=torch.float64,
            )
            fuel[name] = own + behind
        assert bool(keeps["string"].all()), (driver, keeps)
        ok = keeps["alone"]
        assert bool((fuel["string"][ok] <= fuel["alone"][ok] * (1 + 1e-4)).all()), fuel  # (1e-4: the smooth model)
        if driver == IDMParams():
            assert bool(ok.all()) and float(fuel["string"].sum()) < float(fuel["alone"].sum())
    with pytest.raises(ValueError, match="IPOPT only"):
        solve(es, r, "torch", 1, None, log=None)


@pytest.mark.slow
def test_string_oracle_app_sample_and_evaluate(tmp_path, capsys):
    """``python -m eco_torchrl.oracle platoon.pattern='av human*2' every=2``: the string's oracle on events
    0, 2, ... with the car-alone optimum beside it, its file recording the string; ``evaluate.py every=2
    oracle=<dir>`` with the same string gives every row its share of the oracle's string saving, and
    with another string (or the torch solver for a string) one ``error:`` line and exit code 2."""
    from conftest import run_app

    from eco_torchrl.apps.config import compose
    from eco_torchrl.apps.oracle import run
    from eco_torchrl.data import build_splits

    data = _files(tmp_path, n=20)
    od = tmp_path / "oracle"
    cfg = compose(
        "oracle", [*data, "oracle.n_jobs=1", "oracle.compare_events=0", "every=2", "platoon.pattern=av human*2"]
    )
    m = run(cfg, od)
    test = build_splits(cfg.data).test
    assert m["n_events"] == len(range(0, len(test), 2)) and m["split"].endswith("test[::2]")
    assert set(m["models"]) == {"human", "idm", "oracle", "oracle_alone"}
    assert m["oracle"]["string"] == {"pattern": "av human*2", "driver": "ngsim_ga", "b_max": 8.0}
    pl = {row: b["platoon"] for row, b in m["models"].items()}
    assert pl["oracle"]["string_saving_share_of_oracle"] == 1.0 and pl["oracle"]["collisions_behind"] == 0
    s = {row: b["string"]["vt_micro"]["saving_vs_baseline_pct"] for row, b in pl.items()}
    assert s["oracle"] > s["idm"] and pl["oracle"]["last_car_distance_vs_baseline_pct"] >= -1e-3  # (its end rule)
    assert m["oracle"]["behind_lag_max_m"] <= 1e-3
    d = torch.load(od / tj.FILE, weights_only=True)
    assert d["names"] == test.names[::2] and d["string"]["pattern"] == "av human*2"
    capsys.readouterr()
    ev_args = [*data, "every=2", f"oracle={od}", "fuel_models=[vt_micro]"]
    assert run_app("evaluate.py", *ev_args, "platoon.pattern=av human*2", f"hydra.run.dir={tmp_path / 'ev'}") == 0
    ev = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert ev["sample"] == {"every": 2, "of_events": len(test), "label": "test[::2]"}
    e = {row: b["platoon"] for row, b in ev["models"].items()}
    assert e["oracle"]["string"]["vt_micro"]["saving_vs_baseline_pct"] == pytest.approx(s["oracle"], abs=1e-6)
    assert e["idm"]["string_saving_share_of_oracle"] == pytest.approx(s["idm"] / s["oracle"], rel=1e-6)
    for bad in ("platoon.pattern=av human*3", "platoon.pattern=av"):
        capsys.readouterr()
        assert run_app("evaluate.py", *ev_args, bad, f"hydra.run.dir={tmp_path / 'bad'}") == 2
        err = [ln for ln in capsys.readouterr().err.strip().splitlines() if not ln.startswith("[eco_torchrl] note:")]
        assert len(err) == 1 and err[0].startswith("error: oracle: ") and "string" in err[0], err
    with pytest.raises(SystemExit) as ex:
        run(compose("oracle", [*data, "oracle.solver=torch", "platoon.pattern=av human*2"]), tmp_path / "t")
    assert ex.value.code == 2 and "ipopt only" in capsys.readouterr().err
    with pytest.raises(SystemExit) as ex:
        run(compose("oracle", [*data, "every=0"]), tmp_path / "z")
    assert ex.value.code == 2 and capsys.readouterr().err.strip().startswith("error: every: ")


TESLA = "power:2022 Tesla Model 3 RWD thrml"


def test_oracle_objective_is_checked():
    for kw, msg in (
        ({"objective": "copert"}, "objective: must be vt_micro or power:<vehicle>"),
        ({"objective": TESLA}, "torch solver only"),  # IPOPT minimises VT-Micro
        ({"objective": TESLA, "solver": "torch"}, "torch solver only"),  # its solver comparison is IPOPT's
    ):
        with pytest.raises(ValueError, match=msg):
            load(compose("oracle", [f"oracle.{k}={v!r}" for k, v in kw.items()]))
    load(compose("oracle", [f"oracle.objective={TESLA!r}", "oracle.solver=torch", "oracle.compare_events=0"]))


def test_ev_oracle_minimises_the_cars_energy():
    """The oracle for an electric car (its power model, kinetic energy at what braking recovers) spends
    no more of that energy than VT-Micro's plan, feasibly; VT-Micro's plan burns no more fuel."""
    pytest.importorskip("fastsim", reason="FASTSim not installed: pip install -e '.[fastsim]' (its vehicle files)")
    from eco_torchrl.control.oracle.solve import event_fuel_ml
    from eco_torchrl.physics.fuel_models import fuel_rate
    from eco_torchrl.physics.metrics import step_masks

    t = np.arange(120) * 0.1
    lead = 10 + 2.5 * np.sin(t / 1.5)
    es = events(event(lead, np.full(120, 10.0), 18.0), event(lead[:90] + 1, np.full(90, 10.5), 25.0))
    kw = dict(solver="torch", compare_events=0, torch_outer=4, torch_inner=80)
    r_vt, r_ev = rules(**kw), rules(objective=TESLA, **kw)
    (_, tr_vt, _), (_, tr_ev, chk_ev) = _replayed(es, r_vt, "torch"), _replayed(es, r_ev, "torch")

    def ev_energy(tr):
        _, step_m, _ = step_masks(tr["length"], tr["v"].shape[1])
        return (fuel_rate(TESLA, tr["v"].double(), tr["accel"].double()) * step_m).sum(1)

    assert bool((ev_energy(tr_ev) <= ev_energy(tr_vt) * (1 + 1e-3)).all())
    assert bool((event_fuel_ml(tr_vt, r_vt) <= event_fuel_ml(tr_ev, r_vt) * (1 + 1e-3)).all())
    for k in HARD:
        assert float(chk_ev[k].max()) <= 0.05, (k, chk_ev[k])


def test_ipopt_cache_reuses_a_result_only_for_the_same_problem(tmp_path):
    """The per-event cache of an interrupted run is keyed by the rules and the problem's own data: an event of
    the same name with another start is solved again, the unchanged one reused."""
    n = 40
    t = np.arange(n) * 0.1
    a = event(8.0 + np.sin(t), np.full(n, 8.0), 14.0)
    b = event(np.full(n, 10.0), np.full(n, 10.0), 20.0)
    cache = tmp_path / "events"
    first = solve(events(a, b), rules(), "ipopt", 1, cache=cache)
    assert first["events_reused"] == 0
    b2 = event(np.full(n, 10.0), np.full(n, 10.0), 25.0)  # the same name, another starting gap
    again = solve(events(a, b2), rules(), "ipopt", 1, cache=cache)
    assert again["events_reused"] == 1
    assert torch.equal(again["accel"][0], first["accel"][0])
    assert solve(events(a, b2), rules(), "ipopt", 1, cache=cache)["events_reused"] == 2


def _driven(traj, es, dt=0.1):
    from eco_torchrl.physics.metrics import event_distance

    return event_distance(traj["v"].double(), traj["length"], dt)


def test_the_oracle_at_another_rows_end_positions_reaches_each_of_them():
    """``Rules.end_dist`` (oracle.end_target's row) replaces the human's end position event by event, and
    ``end_offset_pct`` moves either; the plain oracle ends short of the further target, so the rule acts."""
    from eco_torchrl.control.oracle.problem import end_distance, end_reach, human_distance
    from eco_torchrl.params import EcoError

    t = np.arange(90) * 0.1
    lead = 9 + 1.5 * np.sin(t / 1.2)
    human = np.concatenate([np.full(10, lead[0]), lead[:-10]])
    es = events(event(lead, human, 16.0), event(lead[:70] + 1, human[:70] + 1, 22.0))
    hd = human_distance(es, 0.1)
    plain = _driven(_replayed(es, rules())[1], es)
    target = {"hand[0]": float(hd[0]) * 1.03, "hand[1]": float(hd[1]) * 0.99, "other": 1.0}
    r = Rules.from_cfg(ENV, SAFETY, OracleParams(n_jobs=1), end_dist=target)
    sol, traj, chk = _replayed(es, r)
    got = _driven(traj, es)
    assert bool(sol["converged"].all()) and float(chk["end_position_m"].max()) <= r.p.check_tol
    assert float(got[0]) >= target["hand[0]"] - 1e-3 > float(plain[0])  # further than the plain oracle goes
    assert float(got[1]) >= target["hand[1]"] - 1e-3
    off = rules(end_offset_pct=2.0)
    assert torch.allclose(end_distance(es, off), hd * 1.02)
    far = rules(end_offset_pct=45.0)  # beyond where the gap rule could hold at the end: capped at the reach
    reach = end_reach(es, far)
    assert bool((reach < hd * 1.45).all()) and torch.allclose(end_distance(es, far), reach)
    assert torch.allclose(end_distance(es, far, capped=False), hd * 1.45)
    assert torch.allclose(
        end_distance(es, r), torch.tensor([target["hand[0]"], target["hand[1]"]], dtype=torch.float64)
    )
    with pytest.raises(EcoError, match="1 of the 2 events"):
        end_distance(es, Rules.from_cfg(ENV, SAFETY, OracleParams(), end_dist={"hand[0]": 1.0}))


def test_oracle_end_target_reads_an_evaluations_trajectories(tmp_path, capsys):
    """``oracle.end_target=<evaluate run dir>``: the oracle ends where that evaluation's row ended, event by event;
    a row that is not there, or a dir without trajectories.npz, is one line."""
    from eco_torchrl.apps.evaluate import compare_models
    from eco_torchrl.apps.oracle import run
    from eco_torchrl.data import build_splits
    from eco_torchrl.evaluation.trajectories import row_distances

    data = _files(tmp_path)
    ecfg = compose("evaluate", data)
    splits = build_splits(ecfg.data)
    ev = tmp_path / "eval"
    e = compare_models(ecfg, splits, splits.test, ["human", "idm"], trajectories_to=ev / "trajectories.npz")
    idm_dist = row_distances(ev, "idm")
    assert set(idm_dist) == set(splits.test.names)
    od = tmp_path / "oracle"
    m = run(
        compose(
            "oracle",
            [*data, "oracle.n_jobs=1", "oracle.compare_events=0", f"oracle.end_target={ev}", "oracle.end_row=idm"],
        ),
        od,
    )
    assert m["oracle"]["end_target"]["row"] == "idm" and m["oracle"]["events_hard_violated"] == 0
    assert "end_dist" not in m["oracle"]["rules"]  # (the per-event targets are the evaluation's, not repeated)
    assert m["models"]["oracle"]["distance_gap_vs_human_pct"] == pytest.approx(
        e["models"]["idm"]["distance_gap_vs_human_pct"], abs=0.02
    )
    assert "end positions: row idm of" in capsys.readouterr().out
    for bad, says in (
        ("oracle.end_row=nope", "no row 'nope'"),
        (f"oracle.end_target={tmp_path}", "no trajectories.npz"),
    ):
        over = [*data, "oracle.n_jobs=1", "oracle.compare_events=0", f"oracle.end_target={ev}", bad]
        with pytest.raises(SystemExit) as ex:
            run(compose("oracle", over), tmp_path / "bad")
        err = capsys.readouterr().err.strip().splitlines()
        assert (
            ex.value.code == 2 and len(err) == 1 and err[0].startswith("error: oracle.end_target: ") and says in err[0]
        ), err
