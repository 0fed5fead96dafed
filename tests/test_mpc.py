"""The MPC baseline (eco_torchrl.control.mpc): bounds, no collision on a braking event it can
handle, the batched QP equal to per-event QPs and to the authors' cvxpy formulation, the solver
fallback, the fuel surrogate, and the evaluate.py entry point."""

import numpy as np
import pytest
import torch

pytest.importorskip("osqp", reason="the MPC needs osqp (pip install -e '.[mpc]')")

from eco_torchrl.apps.config import compose, load  # noqa: E402
from eco_torchrl.control.fuel_surrogate import fit_fuel_surrogate  # noqa: E402
from eco_torchrl.control.mpc import BatchedMPC, mpc_policy  # noqa: E402
from eco_torchrl.data.events import from_arrays  # noqa: E402
from eco_torchrl.env.rollout import env_trajectories, metrics_of  # noqa: E402
from eco_torchrl.params import MPCParams  # noqa: E402
from eco_torchrl.physics.fuel import vt_micro_fuel_rate  # noqa: E402

DT = 0.1


def braking_event(v0=15.0, v_end=3.0, decel=1.5, gap0=20.0, T=300):
    """Lead and follower cruise at v0, then the lead brakes at ``decel`` (within a_min = -2) to
    v_end and holds it; the recorded follower copies the lead 1 s later."""
    t = np.arange(T) * DT
    vl = np.clip(v0 - decel * np.clip(t - 5.0, 0, None), v_end, None)
    vf = np.concatenate([np.full(10, v0), vl[:-10]])
    gap = np.empty(T)
    gap[0] = gap0
    for i in range(1, T):
        gap[i] = gap[i - 1] + DT * (vl[i] - vf[i])
    return np.stack([gap, vf, vl - vf, vl], 1)


@pytest.fixture(scope="module")
def env_cfg():
    return compose("evaluate", ["safety=none"]).env


@pytest.mark.parametrize("w_fuel", [0.0, 0.5])
def test_mpc_respects_bounds_and_never_collides_on_braking_event(env_cfg, w_fuel):
    es = from_arrays(
        [braking_event(), braking_event(v0=20.0, v_end=1.0, decel=2.0, gap0=30.0, T=400)],
        ["brake", "hard brake"],
        "hand",
    )
    pol = mpc_policy(MPCParams(w_fuel=w_fuel), env_cfg, es)
    tr = env_trajectories(es, pol, env_cfg)
    m = metrics_of(tr, env_cfg)
    a = tr["accel"][:, : int(tr["length"].max()) - 1]
    assert (tr["length"] == es.length).all()  # driven to the end, no collision cut it short
    assert m["collisions"] == 0 and m["gap_min"] > 0.5
    assert float(a.min()) >= env_cfg.a_min - 1e-6 and float(a.max()) <= env_cfg.a_max + 1e-6
    assert float(a.min()) < -1.0  # it did have to brake
    assert float(tr["v"].min()) >= 0.0
    s = pol.summary(tr["length"])
    assert s["mpc_solver_failures"] == 0 and s["mpc_gap_slack_steps"] == 0


def test_stopped_lead_needs_a_standstill_gap(env_cfg):
    """Zhu et al.'s d0 = 0 aims at a zero gap behind a stopped lead, and the env's speed floor
    (0.01 m/s) then creeps into it; with a standstill gap (IDM's s0 = 2 m) the MPC stops and holds."""
    es = from_arrays([braking_event(v0=15.0, v_end=0.0, decel=1.5, gap0=25.0, T=500)], ["stop"], "hand")
    zhu = metrics_of(env_trajectories(es, mpc_policy(MPCParams(), env_cfg, es), env_cfg), env_cfg)
    held = metrics_of(env_trajectories(es, mpc_policy(MPCParams(standstill=2.0), env_cfg, es), env_cfg), env_cfg)
    assert zhu["collisions"] == 1
    assert held["collisions"] == 0 and held["gap_min"] > 1.0


def _states(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(3, 20, n), rng.uniform(3, 40, n), rng.uniform(-3, 3, n)  # v, gap, rel


@pytest.mark.parametrize("w_fuel", [0.0, 0.5])
def test_batched_qp_equals_per_event_qps(w_fuel):
    v, g, r = _states(12)
    p = MPCParams(w_fuel=w_fuel, eps_abs=1e-7)
    a_batch = BatchedMPC(p, -2.0, 2.0, DT).solve(v, g, r)[0]
    single = BatchedMPC(p, -2.0, 2.0, DT)
    a_one = np.array([single.solve(v[i : i + 1], g[i : i + 1], r[i : i + 1])[0][0] for i in range(12)])
    np.testing.assert_allclose(
        a_batch, a_one, atol=1e-4
    )  # OSQP's stopping tolerance eps_abs = 1e-7 on a 10-step QP, in m/s^2


def _authors_qp(x0, vl=None, N: int = 10, h: float = 1.2):
    """Zhu et al.'s MPC written state-space style in cvxpy (their notebook's form): the first action from
    state x0 = (s, r, v). ``vl`` [N + 1]: the leader's future speeds, their changes a known input
    (s' = s + dt r - dt^2/2 u + dt/2 dvl, r' = r - dt u + dvl); None: the leader keeps its speed."""
    cp = pytest.importorskip("cvxpy", reason="the cross-check needs cvxpy")
    A = np.array([[1, DT, 0], [0, 1, 0], [0, 0, 1]])
    Bm = np.array([-0.5 * DT**2, -DT, DT])
    u, x = cp.Variable(N), cp.Variable((3, N + 1))
    cost, cons = 0, [x[:, 0] == x0]
    for k in range(N):
        cost += cp.square((x[0, k] - h * x[2, k]) / 10) + cp.square(x[1, k] / 8)
        if k >= 1:
            cost += cp.square((u[k] - u[k - 1]) / DT / 60)
        step = A @ x[:, k] + Bm * u[k]
        if vl is not None:
            dvl = vl[k + 1] - vl[k]
            step = step + np.array([0.5 * DT * dvl, dvl, 0.0])
        cons += [x[:, k + 1] == step, x[0, k] >= 0, x[2, k] >= 0, x[2, k] <= 41, u[k] >= -2, u[k] <= 2]
    cost += cp.square((x[0, N] - h * x[2, N]) / 10) + cp.square(x[1, N] / 8)
    cp.Problem(cp.Minimize(cost), cons).solve(solver=cp.CLARABEL)
    return u.value[0]


def test_condensed_qp_matches_authors_formulation():
    """Zhu et al.'s MPC in their notebook's form (``_authors_qp``) gives the same first action as the
    condensed batched QP, where their hard constraints are feasible."""
    v, g, r = _states(3, seed=1)
    a = BatchedMPC(MPCParams(eps_abs=1e-7), -2.0, 2.0, DT).solve(v, g, r)[0]
    ref = np.array([_authors_qp(np.array([g[i], r[i], v[i]])) for i in range(3)])
    np.testing.assert_allclose(a, ref, atol=1e-4)  # OSQP (eps 1e-7) vs Clarabel: two solvers' stopping tolerances


def test_preview_qp_matches_the_state_space_formulation():
    """With a preview the leader's future speeds drive the prediction: the state-space form with the
    leader's speed changes as a known input (``_authors_qp`` with ``vl``) gives the condensed QP's first
    action; a leader that keeps its speed is the MPC without a preview, and one about to brake makes it
    brake earlier."""
    N = 10
    v, g, r = _states(3, seed=2)
    rng = np.random.default_rng(3)
    vl = (v + r)[:, None] + np.cumsum(np.concatenate([np.zeros((3, 1)), rng.uniform(-0.3, 0.1, (3, N))], 1), 1)
    mpc = BatchedMPC(MPCParams(eps_abs=1e-7), -2.0, 2.0, DT)
    a = mpc.solve(v, g, r, dr=vl - vl[:, :1])[0]
    ref = np.array([_authors_qp(np.array([g[i], r[i], v[i]]), vl[i]) for i in range(3)])
    np.testing.assert_allclose(a, ref, atol=1e-4)  # two solvers' stopping tolerances, as above
    flat = BatchedMPC(MPCParams(eps_abs=1e-7), -2.0, 2.0, DT)
    np.testing.assert_allclose(flat.solve(v, g, r, dr=np.zeros((3, N + 1)))[0], flat.solve(v, g, r)[0], atol=1e-9)
    v1, g1, r1 = np.array([15.0]), np.array([18.0]), np.array([0.0])  # at the desired gap, unbounded actions
    slowing = (15.0 - 0.2 * np.arange(N + 1))[None, :]
    told = flat.solve(v1, g1, r1, dr=slowing - 15.0)[0]
    assert -2.0 < told[0] < flat.solve(v1, g1, r1)[0][0] - 0.05  # the leader will slow: it slows now


def test_the_preview_reads_the_leaders_future_and_holds_its_last_speed():
    """``lead_preview``: v_lead[t + k] within the record, the last recorded speed past its end (never a
    padded value); a preview MPC driven on events reads it, and needs the events to run."""
    from eco_torchrl.physics.observation import lead_preview

    v_lead = torch.tensor([[1.0, 2.0, 3.0, float("nan")], [5.0, 6.0, 7.0, 8.0]], dtype=torch.float64)
    length = torch.tensor([3, 4])
    got = lead_preview(v_lead, length, torch.tensor([0, 0, 1]), torch.tensor([0, 2, 1]), [0, 1, 2, 5])
    assert got.tolist() == [[1.0, 2.0, 3.0, 3.0], [3.0, 3.0, 3.0, 3.0], [6.0, 7.0, 8.0, 8.0]]
    with pytest.raises(ValueError, match="mpc.preview_s: the preview needs the events"):
        mpc_policy(MPCParams(preview_s=1.0), compose("evaluate", []).env)


def test_a_preview_mpc_follows_a_braking_leader_more_smoothly(env_cfg):
    """Told the leader's next second, the MPC brakes sooner and less hard than the one that assumes the
    leader keeps its speed; a noisy preview is reproducible under its seed."""
    es = from_arrays([braking_event(v0=18.0, v_end=4.0, decel=2.0, gap0=25.0, T=300)], ["brake"], "hand")

    def drive(**kw):
        return env_trajectories(es, mpc_policy(MPCParams(**kw), env_cfg, es), env_cfg)

    blind, told = drive(), drive(preview_s=1.0)
    n = int(es.length[0]) - 1
    assert float(told["accel"][0, :n].min()) > float(blind["accel"][0, :n].min())
    first = lambda tr: int((tr["accel"][0, :n] < -0.5).nonzero()[0])  # noqa: E731
    assert first(told) < first(blind)
    noisy = [drive(preview_s=1.0, preview_noise=0.5, preview_seed=7)["accel"] for _ in range(2)]
    assert torch.equal(noisy[0], noisy[1]) and not torch.equal(noisy[0], told["accel"])


def test_solver_failure_falls_back_and_is_counted():
    v, g, r = np.array([10.0, 10.0]), np.array([5.0, 30.0]), np.array([-3.0, 1.0])
    m = BatchedMPC(MPCParams(max_iter=1, polish=False), -2.0, 2.0, DT)
    a, failed, _ = m.solve(v, g, r)
    assert failed.all() and m.stats["failures"] == 2
    np.testing.assert_array_equal(a, [-2.0, 0.0])  # a_min when closing in, else 0


def test_infeasible_event_does_not_break_the_batch():
    """A block that cannot keep gap >= 0 (too close, closing fast) uses the slack; the others are solved."""
    v, g, r = np.array([15.0, 15.0]), np.array([0.5, 25.0]), np.array([-8.0, 0.0])
    m = BatchedMPC(MPCParams(), -2.0, 2.0, DT)
    a, failed, slack = m.solve(v, g, r)
    assert not failed.any()
    assert slack.tolist() == [True, False]
    assert a[0] == pytest.approx(-2.0, abs=1e-6)  # an active bound, to OSQP's tolerance


def test_fuel_surrogate_fit_is_convex_and_close():
    s = fit_fuel_surrogate()
    assert s.r2 > 0.999 and s.max_err < 0.4
    c = s.coeffs(np.linspace(0, s.v_max, 50))
    assert (c[:, 2] >= 0).all() and (c[:, 3] >= 0).all()
    v, a = np.meshgrid(np.linspace(0, 22, 12), np.linspace(-2, 2, 9), indexing="ij")
    ref = vt_micro_fuel_rate(torch.from_numpy(v), torch.from_numpy(a)).numpy()
    assert np.abs(s(v, a) - ref).max() <= s.max_err + 0.05
    q = fit_fuel_surrogate(basis="quadratic")
    assert q.max_err > s.max_err  # the a+ terms are what buys the accuracy


def test_bad_mpc_config_is_one_line_error():
    with pytest.raises(ValueError, match=r"^mpc\.horizon: must be >= 2"):
        load(compose("evaluate", ["mpc.horizon=1"]))
    cfg = compose("evaluate", ["mpc=eco"])
    assert cfg.mpc.name == "mpc_eco" and cfg.mpc.w_fuel > 0 and cfg.mpc.horizon == 10


def test_bad_mpc_override_fails_with_one_line(tmp_path, monkeypatch, capsys):
    from eco_torchrl.apps import evaluate as apps

    cfg = compose("evaluate", ["policy=mpc", "mpc.horizon=1", "data.n_events=20"])
    monkeypatch.setattr(apps, "run_dir", lambda: tmp_path)
    with pytest.raises(SystemExit) as e:
        apps.run_evaluation(cfg)
    assert e.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == "error: mpc.horizon: must be >= 2, got 1"


def test_evaluate_policy_mpc_writes_mpc_row(tmp_path, monkeypatch):
    from eco_torchrl.apps import evaluate as apps

    cfg = compose("evaluate", ["policy=mpc", "data.n_events=20", "env.eval_batch=64"])
    monkeypatch.setattr(apps, "run_dir", lambda: tmp_path)
    res = apps.run_evaluation(cfg)
    row = res["models"]["mpc"]
    assert {"human", "idm", "mpc"} <= set(res["models"])
    assert row["collisions"] == 0 and row["mpc_solver_failures"] == 0
    assert "fuel_saving_vs_human_pct" in row
    assert (tmp_path / "metrics.json").is_file()
