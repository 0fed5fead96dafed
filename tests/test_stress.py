"""Stress suite: scenario families, collision avoidability, the safety filter on hand-made cases, the CLI."""

import json

import numpy as np
import pytest
import torch

from eco_torchrl.apps.config import compose
from eco_torchrl.apps.stress import main
from eco_torchrl.data import from_arrays
from eco_torchrl.data.loaders import load_npz as load_events
from eco_torchrl.data.loaders import save_events
from eco_torchrl.data.scenarios import A_LEAD_MAX, FAMILIES, V_LEAD_MAX, build_arrays, build_events, sample
from eco_torchrl.env.rollout import model_trajectories
from eco_torchrl.env.safety import filter_params
from eco_torchrl.physics import IDMParams
from eco_torchrl.physics.avoidability import (
    classify_collisions,
    emergency_brake_min_gap,
    first_collision_step,
    last_exogenous_step,
)

torch.set_num_threads(1)
DT = 0.1


def ghost_event(v_lead, v0, gap0, jumps=()):
    """A (T, 4) event: follower state at row 0, lead speeds, gap jumps {step: metres}."""
    v_lead = np.asarray(v_lead, dtype=np.float64)
    T = len(v_lead)
    jump = np.zeros(T)
    for t, j in jumps:
        jump[t] = j
    gap = gap0 + np.cumsum(jump)
    v = v_lead.copy()
    v[0] = v0
    rel = np.zeros(T)
    rel[0] = v_lead[0] - v0
    return np.stack([gap, v, rel, v_lead], -1)


def braking_lead(v, decel, t_brake_s, T):
    vl = np.full(T, float(v))
    for t in range(int(t_brake_s / DT) + 1, T):
        vl[t] = max(vl[t - 1] - decel * DT, 0.0)
    return vl


@pytest.fixture(scope="module")
def cfg():
    import eco_torchrl.apps.config  # noqa: F401  (registers the schema)

    return compose("stress")


def run_idm(cfg, arrays, safety):
    es = from_arrays(arrays, [f"e{i}" for i in range(len(arrays))], "test")
    traj = model_trajectories(
        "idm", es, cfg.env, cfg.reward, IDMParams(**cfg.idm), safety=filter_params(cfg.safety) if safety else None
    )
    cls = classify_collisions(
        traj["v"],
        traj["gap"],
        traj["rel"],
        traj["length"],
        es.length,
        es.td["v_lead"],
        es.td["lead_jump"],
        cfg.env.a_emergency,
        cfg.env.dt,
        cfg.env.gap_update,
    )
    return traj, cls


def test_avoidable_hard_braking_is_prevented_by_the_filter(cfg):
    # 15 m/s, 20 m gap; after 1 s the leader brakes at 6 m/s^2 to a stop. The calibrated IDM brakes at
    # most env.a_min = -2 m/s^2 and hits it; full braking (-8) from the start would have stopped in time.
    ev = ghost_event(braking_lead(15.0, 6.0, 1.0, 101), 15.0, 20.0)
    traj, cls = run_idm(cfg, [ev], safety=False)
    assert bool(cls["collided"][0]) and bool(cls["avoidable"][0])
    assert int(cls["t0"][0]) == 0
    traj, cls = run_idm(cfg, [ev], safety=True)
    assert not bool(cls["collided"][0])
    L = int(traj["length"][0])
    assert L == 101 and float(traj["gap"][0, :L].min()) >= cfg.safety.standstill_gap - 0.1
    assert bool(traj["emergency_brake"][0].any())


def test_unavoidable_cut_in_is_classified_unavoidable(cfg):
    # at 20 m/s a car cuts in 1.5 m ahead at 10 m/s: no braking can avoid it, filter or not
    vl = np.full(101, 20.0)
    vl[20:] = 10.0
    ev = ghost_event(vl, 20.0, 40.0, jumps=[(20, 1.5 - 40.0)])
    for safety in (False, True):
        _, cls = run_idm(cfg, [ev], safety)
        assert bool(cls["collided"][0]) and not bool(cls["avoidable"][0])
        assert int(cls["t0"][0]) == 20 and float(cls["brake_gap_min"][0]) < 0


def test_emergency_brake_min_gap_matches_the_braking_distance():
    # stopped leader 10 m ahead, follower at 10 m/s braking at 8 m/s^2: about 10^2 / 16 = 6.25 m to stop
    T = 40
    vl = torch.zeros(1, T, dtype=torch.float64)
    g = emergency_brake_min_gap(
        torch.tensor([10.0]),
        torch.tensor([10.0]),
        torch.tensor([-10.0]),
        torch.tensor([0]),
        vl,
        torch.zeros(1, T),
        torch.tensor([T]),
        -8.0,
    )
    assert abs(float(g[0]) - (10.0 - 6.25)) < 8.0 * DT * DT
    # the same from t0 = 5 ignores the steps before it (a jump there of -5 m is applied only later)
    jumps = torch.zeros(1, T)
    jumps[0, 3] = -5.0
    g2 = emergency_brake_min_gap(
        torch.tensor([10.0]),
        torch.tensor([10.0]),
        torch.tensor([-10.0]),
        torch.tensor([5]),
        vl,
        jumps,
        torch.tensor([T]),
        -8.0,
    )
    assert torch.allclose(g, g2)


def test_the_braking_follower_runs_to_the_event_end_not_to_the_crash():
    # a policy that crashes at step 2 (recorded length 3) into a stopped car 5 m ahead of a follower at
    # 20 m/s: full braking needs 25 m, so it would crash too, only later (step ~3-4): unavoidable
    T = 50
    z = torch.zeros(1, T)
    v, gap, rel = z.clone(), z.clone(), z.clone()
    v[0, :3] = torch.tensor([20.0, 20.0, 20.0])
    gap[0, :3] = torch.tensor([5.0, 3.0, -1.0])
    rel[0, :3] = -v[0, :3]
    cls = classify_collisions(
        v,
        gap,
        rel,
        torch.tensor([3]),
        torch.tensor([T]),
        torch.zeros(1, T, dtype=torch.float64),
        torch.zeros(1, T),
        -8.0,
    )
    assert bool(cls["collided"][0]) and not bool(cls["avoidable"][0]) and int(cls["step"][0]) == 2
    # with a 30 m gap full braking stops in time: avoidable
    gap[0, :3] = torch.tensor([30.0, 28.0, -1.0])
    cls = classify_collisions(
        v,
        gap,
        rel,
        torch.tensor([3]),
        torch.tensor([T]),
        torch.zeros(1, T, dtype=torch.float64),
        torch.zeros(1, T),
        -8.0,
    )
    assert bool(cls["avoidable"][0]) and float(cls["brake_gap_min"][0]) > 4.0


def test_collision_step_and_last_exogenous_change():
    gap = torch.tensor([[5.0, 3.0, -1.0, 0.0], [5.0, 4.0, 3.0, 2.0], [5.0, 1.0, 0.5, -0.2]])
    k = first_collision_step(gap, torch.tensor([4, 4, 3]))
    assert k.tolist() == [2, -1, -1]  # row 2's negative gap lies past its length
    jumps = torch.zeros(3, 4)
    jumps[0, 1] = -3.0
    jumps[0, 3] = 2.0  # after the collision: not its cause
    assert last_exogenous_step(jumps, torch.tensor([2, 3, 0])).tolist() == [1, 0, 0]


@pytest.mark.parametrize("name", list(FAMILIES))
def test_families_stay_within_physical_limits(name):
    fam = FAMILIES[name]
    theta = sample(fam, 12, [0, 1])
    theta[:4] = np.round(theta[:4])  # corners of the parameter cube
    arrays = build_arrays(fam, theta, DT, -8.0, [0, 2])
    es = from_arrays(arrays, [str(i) for i in range(len(arrays))], "t")
    vl, jump = es.td["v_lead"].numpy(), es.td["lead_jump"].numpy()
    assert vl.min() >= 0 and vl.max() <= V_LEAD_MAX
    a = np.diff(vl, axis=1) / DT
    smooth = jump[:, 1:] == 0  # a cut-in/out changes the leader: its speed may step there
    assert a[smooth].min() >= -8.0 - 1e-9 and a[smooth].max() <= A_LEAD_MAX + 1e-9
    assert es.length.min() == round(fam.duration_s / DT) + 1
    assert (es.td["gap"][:, 0] >= 0).all() and (es.td["v"][:, 0] >= 0).all()
    # the env sees exactly the jumps that were built (rebuilt from the same parameters and seed)
    again = build_arrays(fam, theta, DT, -8.0, [0, 2])
    assert all(np.array_equal(x, y) for x, y in zip(arrays, again))
    if name == "cut_in":
        assert ((jump < 0).sum(axis=1) == 1).all()
    elif name == "cut_out":
        assert ((jump > 0).sum(axis=1) == 1).all()
    else:
        assert not jump.any()


def test_event_file_round_trip(tmp_path):
    es = build_events(FAMILIES["cut_in"], sample(FAMILIES["cut_in"], 3, 0), DT, -8.0, 0)
    path = save_events(tmp_path / "cases.npz", es.arrays(), es.names)
    with np.load(path, allow_pickle=False) as z:
        assert z["values"].dtype == np.float64 and z["values"].shape[1] == 4
        assert z["offsets"].dtype == np.int64 and z["offsets"].tolist()[-1] == z["values"].shape[0]
        assert z["names"].dtype.kind == "U"
    arrays, names = load_events(path)
    assert [n.split(":", 1)[1][:-1] for n in names] == es.names  # labels "cases.npz[i:<name>]"
    assert all(np.array_equal(a, b) for a, b in zip(arrays, es.arrays()))
    back = from_arrays(arrays, names, "files")
    assert torch.equal(back.td["lead_jump"], es.td["lead_jump"])


@pytest.mark.parametrize(
    "args,key",
    [
        (["policy=mpc"], "policy"),
        (["policy=checkpoint"], "checkpoint"),
        (["checkpoint=/nonexistent/run"], "checkpoint"),
        (["families=[cut_in,nope]"], "families[1]"),
        (["mode=fly"], "mode"),
        (["n_per_family=0"], "n_per_family"),
        (["falsify.method=bayes"], "falsify.method"),
        (["bogus=1"], "bogus"),
        (["n_per_family=many"], "n_per_family"),
    ],
)
def test_bad_config_is_one_error_line(args, key, capsys, tmp_path):
    assert main(args + [f"hydra.run.dir={tmp_path}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {key}: "), err


def test_run_writes_stress_json(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["n_per_family=4", "families=[hard_brake,cut_in]", "safety=none", f"hydra.run.dir={out}"]) == 0
    r = json.loads((out / "stress.json").read_text())
    assert r["complete"] and json.loads((out / "metrics.json").read_text()) == r
    for fam in ("hard_brake", "cut_in"):
        f = r["families"][fam]
        for k in ("scenarios", "collisions", "avoidable_collisions", "gap_min", "ttc_min", "shield_active_frac"):
            assert k in f
        assert f["scenarios"] == 4 and f["shield_active_frac"] is None
        assert 0 <= f["avoidable_collisions"] <= f["collisions"] <= 4
    assert r["total"]["scenarios"] == 8
    assert r["total"]["collisions"] == sum(r["families"][f]["collisions"] for f in r["families"])
    assert "| hard_brake |" in (out / "table.md").read_text()
    assert "[stress] hard_brake" in capsys.readouterr().out


def test_falsify_finds_and_reproduces_avoidable_collisions(tmp_path):
    pytest.importorskip("cmaes", reason="falsify.method=cmaes needs the cmaes package")
    out = tmp_path / "fals"
    # the calibrated IDM without the safety layer (braking at most 2 m/s^2) against hard braking
    assert (
        main(
            [
                "mode=falsify",
                "safety=none",
                "falsify.families=[hard_brake]",
                "falsify.generations=2",
                "falsify.popsize=6",
                "falsify.worst=2",
                f"hydra.run.dir={out}",
            ]
        )
        == 0
    )
    r = json.loads((out / "stress.json").read_text())
    f = r["families"]["hard_brake"]
    assert f["evaluated"] == 12 and f["avoidable_collisions"] >= 1
    worst = f["worst"][0]
    assert worst["avoidable_collision"] and worst["score"] < 0 and worst["reproduced"]
    arrays, names = load_events(out / "worst_cases" / "hard_brake.npz")
    assert len(arrays) == 2 and names[0] == f"hard_brake.npz[0:{worst['name']}]"
    assert (out / "worst_cases.npz").is_file() and "hard_brake" in (out / "summary.md").read_text()


# ------------------------------------------------------------ stalls (issue 15)
def test_family_lists_agree():
    """config.py cannot import the generators: its copy of the family names is checked here."""
    from eco_torchrl.params import STRESS_FAMILIES, SUITE_FAMILIES

    assert STRESS_FAMILIES == tuple(FAMILIES)
    assert list(SUITE_FAMILIES) == list(compose("stress").families) and "pull_away" not in SUITE_FAMILIES


def test_pull_away_starts_the_follower_slow_behind_a_leader_that_leaves():
    fam = FAMILIES["pull_away"]
    arr = np.stack(build_arrays(fam, sample(fam, 50, 0), DT, -8.0, 0))
    assert np.all(arr[:, 0, 1] <= 3.0) and np.all(arr[:, 0, 0] >= 3.0)  # slow follower, 3-100 m behind
    assert np.all(arr[:, -1, 3] >= 5.0 - 1e-9)  # every leader ends at cruise speed


def test_stalls_are_counted_per_family_and_in_the_total():
    """A follower that brakes to a standstill behind a leader that pulls away stalls in every scenario;
    the IDM follows every leader and never does."""
    from tensordict.nn import TensorDictModule

    from eco_torchrl.stress.suite import summarise, totals

    cfg = compose("stress")
    fam = FAMILIES["pull_away"]
    es = build_events(fam, sample(fam, 20, [7, 8]), DT, -8.0, [7, 8, 1])
    safety = filter_params(cfg.safety)
    from omegaconf import OmegaConf

    env = OmegaConf.merge(cfg.env, {"eval_batch": len(es)})
    idm = model_trajectories("idm", es, env, cfg.reward, IDMParams(**cfg.idm), safety=safety)
    stop = TensorDictModule(
        lambda obs: torch.full_like(obs[..., :1], -2.0), in_keys=["observation"], out_keys=["action"]
    )
    stand = model_trajectories("stand", es, env, cfg.reward, safety=safety, policy=stop)
    e_idm, _ = summarise(idm, es, cfg.env)
    e_stand, _ = summarise(stand, es, cfg.env)
    assert e_idm["stalled_scenarios"] == 0 and e_idm["stall_frac"] < 0.005  # a start-up from rest: < 0.5 s
    assert e_stand["stalled_scenarios"] == 20 and e_stand["stall_frac"] > 0.5
    assert e_stand["distance_gap_vs_leader_pct"] < -80 < e_idm["distance_gap_vs_leader_pct"]
    assert len(e_stand["stalled_examples"]) == 5
    # no metric may read the command: standing still under a -2 command is not emergency braking
    assert e_stand["emergency_brake_frac"] == 0.0
    t = totals({"a": e_idm, "b": e_stand})
    assert t["stalled_scenarios"] == 20
    assert t["stall_frac"] == pytest.approx(
        (e_stand["stall_frac"] * e_stand["steps"] + e_idm["stall_frac"] * e_idm["steps"])
        / (e_idm["steps"] + e_stand["steps"])
    )


def test_the_run_dir_is_hydra_run_dir_and_other_hydra_overrides_are_errors(tmp_path, capsys):
    """Every tool takes its run dir as hydra.run.dir=<dir>; an override it does not use is an error."""
    out = tmp_path / "here"
    assert main(["n_per_family=2", "families=[cut_in]", "safety=none", f"hydra.run.dir={out}"]) == 0
    assert (out / "stress.json").is_file() and (out / "config.yaml").is_file()
    capsys.readouterr()
    assert main(["n_per_family=2", "hydra.job.chdir=true"]) == 2
    assert capsys.readouterr().err.strip() == (
        "error: hydra.job.chdir: not used by python -m eco_torchrl.stress (it takes hydra.run.dir=<dir> only)"
    )
    assert main(["n_per_family=2", f"out={tmp_path}"]) == 2  # the old key: unknown, never ignored
    assert capsys.readouterr().err.startswith("error: out: ")
