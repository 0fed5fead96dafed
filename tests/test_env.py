import math

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.envs.utils import check_env_specs

from eco_torchrl.apps.config import compose
from eco_torchrl.data import from_arrays, generate_synthetic
from eco_torchrl.env import CarFollowingEnv, human_policy, idm_policy
from eco_torchrl.env.rollout import env_trajectories, human_trajectories, idm_trajectories, metrics_of, replay_env_cfg
from eco_torchrl.physics import IDMParams

CFG = compose("evaluate", ["reward=paper"])  # the reference loop below implements the paper's reward
MU, SIGMA = 0.4226, 0.5436
L_POS = [
    [-7.73452, 0.22946, -0.00561, 9.773e-05],
    [0.02799, 0.0068, -0.00077221, 8.38e-06],
    [-0.0002228, -4.402e-05, 7.90e-07, 8.17e-07],
    [1.09e-06, 4.80e-08, 3.27e-08, -7.79e-09],
]
M_NEG = [
    [-7.73452, -0.01799, -0.00427, 0.00018829],
    [0.02804, 0.00772, 0.00083744, -3.387e-05],
    [-0.00021988, -5.219e-05, -7.44e-06, 2.77e-07],
    [1.08e-06, 2.47e-07, 4.87e-08, 3.79e-10],
]


# ------------------------------------------------------------ an independent per-event reference (numpy scalars)
def ref_fuel(v, a):
    a = min(max(a, -1.5), 3.0) * 3.6
    v = min(max(v, 0.0), 40.0) * 3.6
    K = L_POS if a >= 0 else M_NEG
    return 1000 * math.exp(sum(K[i][j] * v**i * a**j for i in range(4) for j in range(4)))


def ref_reward(gap, v, rel, a, a_prev, w_fuel=1.0):
    ttc = -gap / rel if rel != 0 else math.inf
    f_ttc = math.log(max(ttc, 0.01) / 4) if 0 <= ttc <= 4 else 0.0
    h = gap / max(v, 1e-6)
    f_h = (
        (math.exp(-((math.log(h) - MU) ** 2) / (2 * SIGMA**2)) / (h * SIGMA * math.sqrt(2 * math.pi)))
        if h > 0
        else -1.0
    )
    j = (a - a_prev) / 0.1
    return f_ttc + f_h + w_fuel * (-ref_fuel(v_prev_for_fuel[0], a)) + (-(j**2) / 3600) - (100.0 if gap < 0 else 0.0)


v_prev_for_fuel = [0.0]


def reference_event(ev: np.ndarray, actions, a_init, a_min=-2.0, a_max=2.0, v_min=0.01):
    """One event, one step at a time. ``actions(v, gap, rel, t)`` -> acceleration."""
    v, gap, rel = ev[0, 1], ev[0, 0], ev[0, 2]
    a_prev = a_init
    traj, rewards = [(v, gap, rel)], []
    for t in range(len(ev) - 1):
        a = min(max(actions(v, gap, rel, t), a_min), a_max)
        v_prev_for_fuel[0] = v
        v_n = max(v + 0.1 * a, v_min)
        a = a if v + 0.1 * a >= v_min else (v_n - v) / 0.1  # the acceleration the car realised
        rel_n = ev[t + 1, 3] - v_n
        gap_n = gap + 0.05 * (rel + rel_n)
        rewards.append(ref_reward(gap_n, v_n, rel_n, a, a_prev))
        v, gap, rel, a_prev = v_n, gap_n, rel_n, a
        traj.append((v, gap, rel))
        if gap < 0:
            break
    return np.array(traj), np.array(rewards)


def _table_policy(table: torch.Tensor) -> TensorDictModule:
    class P(torch.nn.Module):
        def forward(self, event, t):
            return table[event, t.clamp_max(table.shape[1] - 1)].unsqueeze(-1)

    return TensorDictModule(P(), in_keys=["event", "t"], out_keys=["action"])


@pytest.fixture(scope="module")
def small():
    return generate_synthetic(10, seed=5)


# ------------------------------------------------------------ specs
@pytest.mark.parametrize("mode", ["train", "eval"])
@pytest.mark.parametrize("B, replicas", [(1, 1), (16, 1), (4, 3)])
def test_check_env_specs(small, mode, B, replicas):
    env = CarFollowingEnv(small, CFG.reward, CFG.env, batch_size=B, mode=mode, replicas=replicas)
    check_env_specs(env)


def _steps(env, n: int, torchrls: bool) -> list:
    """n steps of random actions through the env's own ``step_and_maybe_reset`` or TorchRL's (the step, then a
    partial reset merged by TorchRL): each step's (data, next input)."""
    from torchrl.envs import EnvBase

    td, g, out = env.reset(), torch.Generator().manual_seed(0), []
    for _ in range(n):
        td["action"] = torch.rand(env.batch_size[0], 1, generator=g) * 5 - 3  # (biased to brake: collisions too)
        data, td = EnvBase._step_and_maybe_reset(env, td) if torchrls else env.step_and_maybe_reset(td)
        out.append((data.clone(), td.clone()))
    return out


FUSED_CASES = {
    "train": dict(mode="train"),
    "far starts": dict(mode="train", env={"far_start_prob": 0.5}),
    "a mixture": dict(mode="train", weights=torch.linspace(0.1, 1.0, 10)),
    "replicas": dict(mode="train", replicas=3),
    "drivers behind": dict(mode="train", behind=(2, IDMParams(), 3.0)),
    "a noisy preview": dict(
        mode="train",
        env={"obs": ["v", "gap", "rel", "lead_preview"], "preview_noise": 0.5, "preview_noise_corr_s": 1.0},
    ),
    "eval, a noisy preview": dict(
        mode="eval", record=True, env={"obs": ["v", "gap", "rel", "lead_preview"], "preview_noise": 0.5}
    ),
    "eval": dict(mode="eval", record=True),
    "eval, replicas": dict(mode="eval", record=True, replicas=2),
    "eval, the filter": dict(mode="eval", record=True, safety_filter=True),
}


@pytest.mark.parametrize("case", list(FUSED_CASES))
def test_the_fused_step_and_reset_gives_torchrls_own(small, case):
    """``step_and_maybe_reset`` (the step and the partial reset in one pure function, masks instead of TorchRL's
    merge) returns exactly what TorchRL's own step-then-reset returns, every key of both tensordicts, with the
    same recorded trajectories, over enough steps that events end and slots restart."""
    kw = dict(FUSED_CASES[case])
    env_cfg = {**CFG.env, **kw.pop("env", {})}
    envs = [CarFollowingEnv(small, CFG.reward, env_cfg, batch_size=6, seed=1, **kw) for _ in range(2)]
    ours, theirs = _steps(envs[0], 400, False), _steps(envs[1], 400, True)
    assert sum(int(d["next", "done"].sum()) for d, _ in ours) >= 6  # slots did restart
    for i, (a, b) in enumerate(zip(ours, theirs)):
        for x, y in zip(a, b):
            assert set(x.keys(True, True)) == set(y.keys(True, True)), i
            for key in x.keys(True, True):
                assert torch.equal(x[key], y[key]), (i, key)
    if kw["mode"] == "eval":
        for key, v in envs[0].recorded.items():
            assert torch.equal(v, envs[1].recorded[key]), key


def test_each_replicas_new_episodes_take_its_one_stream_of_draws_in_order(small):
    """Train mode: replica r's k-th new episode (in the order the slots restart, slot order within a step) is
    event floor(N u_k), u_k row k of rand(inf, 4) from its generator: one stream, whatever the ring of draws
    ahead, its refills and its wrap-arounds (short events: many restarts)."""
    arrays = [a[: 3 + i % 4] for i, a in enumerate(small.arrays())]
    es = from_arrays(arrays, [f"e{i}" for i in range(len(arrays))], "unit")
    env = CarFollowingEnv(es, CFG.reward, CFG.env, batch_size=4, mode="train", replicas=2)
    seeds = [4, 7]
    env.set_replica_seeds(seeds)
    starts = [[], []]
    td = env.reset()
    for r in range(2):
        starts[r] += td["event"][env.replica_slots(r)].tolist()
    for _ in range(300):
        td["action"] = torch.zeros(8, 1)
        data, td = env.step_and_maybe_reset(td)
        done = data["next", "done"].reshape(-1)
        for r in range(2):
            sl = env.replica_slots(r)
            starts[r] += td["event"][sl][done[sl]].tolist()
    for r, s in enumerate(seeds):
        u = torch.rand(len(starts[r]), 4, generator=torch.Generator().manual_seed(s), dtype=torch.float64)[:, 0]
        assert len(starts[r]) > 10 * 4 * 8  # many refills of the ring (8 batches of 4 slots)
        assert starts[r] == (u * len(es)).long().tolist(), r


def test_the_train_draws_do_not_depend_on_when_the_ring_is_refilled(small):
    """A restored ``rng_state`` (its generator and the rows it drew ahead) continues the same event draws in a
    fresh env, whatever the ring's refill state; a bare generator state (a checkpoint before the ring) restores
    the generator alone."""
    env = CarFollowingEnv(small, CFG.reward, CFG.env, batch_size=8, mode="train", seed=4)
    _steps(env, 37, False)  # mid-way between two refills
    state, slots = env.rng_state(), env.dynamic_state()
    assert state[0]["ahead"].shape[0] > 0
    later = [d["next", "event"] for d, _ in _steps(env, 300, False)[1:]]
    fresh = CarFollowingEnv(small, CFG.reward, CFG.env, batch_size=8, mode="train", seed=9)
    fresh.set_rng_state(state)
    fresh.set_dynamic_state(slots)
    again = [d["next", "event"] for d, _ in _steps(fresh, 300, False)[1:]]
    assert all(torch.equal(x, y) for x, y in zip(later, again))
    bare = CarFollowingEnv(small, CFG.reward, CFG.env, batch_size=8, mode="train", seed=9)
    bare.set_rng_state([state[0]["generator"]])
    assert bare.rng_state()[0]["ahead"].shape[0] == 0


# ------------------------------------------------------------ equivalence with the reference loop
@pytest.mark.parametrize("B", [3, 10, 16])
def test_random_actions_match_reference(small, B):
    g = torch.Generator().manual_seed(0)
    table = torch.rand(10, small.td["v"].shape[1], generator=g, dtype=torch.float64) * 5 - 1.5  # biased: collisions
    env = CarFollowingEnv(small, CFG.reward, CFG.env, batch_size=B, mode="eval", record=True, dtype=torch.float64)
    rec = env_trajectories(small, _table_policy(table), CFG.env, env=env)
    arrays = small.arrays()
    n_coll = 0
    for e, ev in enumerate(arrays):
        traj, _ = reference_event(ev, lambda v, g_, r, t, e=e: float(table[e, t]), float(small.human_accel()[e, 0]))
        L = len(traj)
        n_coll += traj[-1, 1] < 0
        assert int(rec["length"][e]) == L
        np.testing.assert_allclose(
            rec["v"][e, :L].numpy(), traj[:, 0], rtol=1e-9, atol=1e-9
        )  # the env in float64 vs the per-event float64 reference
        np.testing.assert_allclose(rec["gap"][e, :L].numpy(), traj[:, 1], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(rec["rel"][e, :L].numpy(), traj[:, 2], rtol=1e-9, atol=1e-9)
    assert n_coll > 0  # the biased actions must produce collisions for this test to mean anything


def test_idm_and_rewards_match_reference(small):
    p = IDMParams()

    def idm(v, gap, rel, t):
        s_star = p.s0 + max(0.0, v * p.T - v * rel / (2 * math.sqrt(p.a * p.b)))
        return p.a * (1 - (v / p.v0) ** p.delta - (s_star / max(gap, 0.1)) ** 2)

    N = len(small)
    env = CarFollowingEnv(small, CFG.reward, CFG.env, batch_size=N, mode="eval", dtype=torch.float64)
    td = env.rollout(int(small.length.max()), idm_policy(p), break_when_any_done=False)
    for e, ev in enumerate(small.arrays()):
        traj, rewards = reference_event(ev, idm, float(small.human_accel()[e, 0]))
        L = len(traj)
        assert L == len(ev)
        np.testing.assert_allclose(
            td["next", "observation"][e, : L - 1].numpy(), traj[1:], rtol=1e-9, atol=1e-8
        )  # float64 env vs float64 reference, reordered
        np.testing.assert_allclose(
            td["next", "reward"][e, : L - 1, 0].numpy(), rewards, rtol=1e-7, atol=1e-9
        )  # the reward terms' exp/log in torch vs math: float64, amplified by ln(TTC/4) near TTC = 0
        assert td["next", "truncated"][e, L - 2].item() and not td["next", "terminated"][e, : L - 1].any()
    # the pure batched IDM simulator is the same model
    sim = idm_trajectories(small, p, CFG.env)
    rec = env_trajectories(small, idm_policy(p), CFG.env)
    valid = torch.arange(sim["v"].shape[1])[None] < small.length[:, None]
    assert torch.allclose(
        sim["v"].float()[valid], rec["v"][valid], atol=1e-4
    )  # float64 simulator vs the float32 env: 2 ulp x ~500 steps x ~15 m/s


# ------------------------------------------------------------ reward terms and weights
def _one_step(reward_overrides=(), action=1.0):
    ev = np.array([[20.0, 10.0, 0.0, 10.0], [20.0, 10.0, 0.0, 10.0], [20.0, 10.0, 0.0, 10.0]])
    es = from_arrays([ev], ["hand"], "unit")
    cfg = compose("evaluate", ["reward=paper", *reward_overrides])
    env = CarFollowingEnv(es, cfg.reward, cfg.env, batch_size=1, mode="eval", dtype=torch.float64)
    td = env.reset()
    td["action"] = torch.tensor([[action]], dtype=torch.float64)
    return env.step(td)["next"]


def test_reward_by_hand():
    nxt = _one_step()
    v = 10.1
    gap = 20 + 0.05 * (0.0 - 0.1)
    h = gap / v
    f_h = math.exp(-((math.log(h) - MU) ** 2) / (2 * SIGMA**2)) / (h * SIGMA * math.sqrt(2 * math.pi))
    fuel = ref_fuel(10.0, 1.0)
    jerk = (1.0 - 0.0) / 0.1  # recorded initial acceleration is 0
    expected = 0.0 + f_h - fuel - jerk**2 / 3600
    assert nxt["reward"].item() == pytest.approx(expected, rel=1e-9)  # float64 env step vs the formula by hand
    assert nxt["fuel"].item() == pytest.approx(fuel) and nxt["jerk"].item() == pytest.approx(10.0)
    assert nxt["ttc"].item() == pytest.approx(gap / 0.1) and nxt["headway"].item() == pytest.approx(h)


def test_w_fuel_override_changes_reward_by_fuel_term():
    r1 = _one_step()["reward"].item()
    n2 = _one_step(["reward.w_fuel=2"])
    assert n2["reward"].item() == pytest.approx(
        r1 - n2["fuel"].item(), rel=1e-12
    )  # float64 values of this run: u64-sized roundings
    assert _one_step(["reward.w_fuel=0"])["reward"].item() == pytest.approx(
        r1 + n2["fuel"].item(), rel=1e-12
    )  # (the same)


def test_action_is_clamped():
    nxt = _one_step(action=7.0)
    assert nxt["observation"][0, 0].item() == pytest.approx(10.0 + 0.1 * 2.0)
    nxt = _one_step(action=-7.0)
    assert nxt["observation"][0, 0].item() == pytest.approx(10.0 - 0.1 * 2.0)


# ------------------------------------------------------------ done flags
def test_truncation_vs_termination():
    T = 30
    calm = np.stack([np.full(T, 30.0), np.full(T, 10.0), np.zeros(T), np.full(T, 10.0)], 1)
    close = np.stack([np.full(T, 0.5), np.full(T, 10.0), np.zeros(T), np.full(T, 10.0)], 1)
    es = from_arrays([calm, close], ["calm", "close"], "unit")
    env = CarFollowingEnv(es, CFG.reward, CFG.env, batch_size=2, mode="eval")
    td = env.rollout(T - 1, lambda td: td.set("action", torch.tensor([[0.0], [2.0]])), break_when_any_done=False)
    # calm: truncated exactly at its last step, never terminated
    assert td["next", "truncated"][0, T - 2].item() and not td["next", "truncated"][0, : T - 2].any()
    assert not td["next", "terminated"][0].any()
    # close + accelerate: collision -> terminated, not truncated, penalty
    k = int(td["next", "terminated"][1, :, 0].float().argmax())
    assert td["next", "terminated"][1, k].item() and not td["next", "truncated"][1, k].item()
    assert td["next", "collision"][1, k].item() and td["next", "reward"][1, k].item() < -90
    assert td["next", "done"][1, k].item()


# ------------------------------------------------------------ resets and seeding
def test_partial_reset_only_changes_masked_rows(small):
    env = CarFollowingEnv(small, CFG.reward, CFG.env, batch_size=6, mode="train", seed=1)
    td = env.reset()
    for _ in range(5):
        td = env.step(td.set("action", torch.zeros(6, 1)))
        td = td["next"].clone()
    before = td.clone()
    mask = torch.tensor([True, False, True, False, False, False]).unsqueeze(-1)
    out = env.reset(td.set("_reset", mask))
    keep = ~mask.squeeze(-1)
    assert torch.equal(out["observation"][keep], before["observation"][keep])
    assert torch.equal(out["t"][keep], before["t"][keep]) and (out["t"][keep] == 5).all()
    assert (out["t"][mask.squeeze(-1)] == 0).all()
    ev = out["event"][mask.squeeze(-1)]
    assert torch.allclose(out["observation"][mask.squeeze(-1)], env.init_state[ev])


def test_seed_determines_event_draws(small):
    def draws(seed):
        env = CarFollowingEnv(small, CFG.reward, CFG.env, batch_size=32, mode="train", seed=seed)
        return env.reset()["event"]

    assert torch.equal(draws(3), draws(3)) and not torch.equal(draws(3), draws(4))


def test_rng_state_restores_the_event_draws(small):
    env = CarFollowingEnv(small, CFG.reward, CFG.env, batch_size=32, mode="train", seed=5)
    env.reset()
    state = env.rng_state()
    first, second = env.reset()["event"], env.reset()["event"]
    assert not torch.equal(first, second)  # the draws move on...
    env.set_rng_state(state)
    assert torch.equal(env.reset()["event"], first) and torch.equal(env.reset()["event"], second)  # ...and come back
    other = CarFollowingEnv(small, CFG.reward, CFG.env, batch_size=32, mode="train", seed=9)
    other.set_rng_state(state)  # a fresh env (a resumed run) continues the same sequence
    assert torch.equal(other.reset()["event"], first)


@pytest.mark.parametrize("B", [1, 4, 10, 64])
def test_eval_walks_every_event_exactly_once(small, B):
    env = CarFollowingEnv(small, CFG.reward, CFG.env, batch_size=B, mode="eval", record=True)
    rec = env_trajectories(small, idm_policy(), CFG.env, env=env)
    assert torch.equal(rec["length"], small.length)
    assert env.all_done
    # a second pass restarts cleanly
    rec2 = env_trajectories(small, idm_policy(), CFG.env, env=env)
    assert torch.equal(rec2["v"], rec["v"])


def _stepped(env, policy):
    """The trajectories of ``policy`` through TorchRL's step API: a reset, then ``policy`` and
    ``step_and_maybe_reset`` until every event is done (what ``CarFollowingEnv.drive`` must reproduce)."""
    td = env.reset()
    while not env.all_done:
        _, td = env.step_and_maybe_reset(policy(td))
    return {k: v.clone() for k, v in env.recorded.items()}


@pytest.mark.parametrize("B", [3, 16])
def test_drive_matches_the_step_api_and_a_reused_env_drives_as_a_fresh_one(small, B):
    from eco_torchrl.env.rollout import ReplicaPolicies
    from eco_torchrl.env.safety import with_safety_filter
    from eco_torchrl.params import SafetyParams

    g = torch.Generator().manual_seed(1)
    table = torch.rand(10, small.td["v"].shape[1], generator=g) * 5 - 1.5  # biased up: the filter steps in
    safety, env_cfg = SafetyParams(), CFG.env
    policies = [  # two policies in one batch (replicas), behind the filter; then another pair
        with_safety_filter(ReplicaPolicies([(idm_policy(key="state"), 1), (_table_policy(table), 1)]), safety, env_cfg),
        with_safety_filter(
            ReplicaPolicies([(_table_policy(table.flip(1)), 1), (idm_policy(IDMParams(v0=20.0)), 1)]), safety, env_cfg
        ),
    ]

    def make():
        return CarFollowingEnv(
            small,
            [CFG.reward, CFG.reward],
            CFG.env,
            batch_size=B,
            mode="eval",
            record=True,
            safety_filter=True,
            replicas=2,
        )

    reused = make()
    for policy in policies:
        assert set(reused.inputs_of(policy)) <= {"observation", "state", "event", "t"}  # (only what it reads)
        assert reused.drive(policy, 10_000)
        want = _stepped(make(), policy)
        assert want["shield_active"].any()
        assert set(reused.recorded) == set(want)
        for k, v in want.items():
            assert torch.equal(reused.recorded[k], v), k
    assert not make().drive(policies[0], 3)  # too few steps: not done
    own = TensorDictModule(lambda a: a, in_keys=["action"], out_keys=["action"])  # reads its own last output
    assert reused.inputs_of(own) is None  # (env_trajectories then steps it through step_and_maybe_reset)


# ------------------------------------------------------------ numerics at the edges
def test_near_zero_speed_long_and_short_events():
    T = 5000
    lead = np.concatenate([np.linspace(3, 0, 100), np.zeros(T - 100)])
    stop = np.stack([np.full(T, 5.0), lead, lead - lead, lead], 1)
    tiny = np.array([[10.0, 5.0, 0.0, 5.0], [10.0, 5.0, 0.0, 5.0]])
    es = from_arrays([stop, tiny], ["stop", "tiny"], "unit")
    env = CarFollowingEnv(es, CFG.reward, CFG.env, batch_size=2, mode="eval", record=True)
    brake = TensorDictModule(
        lambda obs: torch.full_like(obs[..., :1], -2.0), in_keys=["observation"], out_keys=["action"]
    )
    rec = env_trajectories(es, brake, CFG.env, env=env)
    assert rec["length"].tolist() == [T, 2]
    assert rec["v"][0, 200:T].min().item() == pytest.approx(0.01)
    train_env = CarFollowingEnv(es, CFG.reward, CFG.env, batch_size=8, mode="train")
    td = train_env.rollout(300, brake, break_when_any_done=False)
    for k in ("observation", "reward", "fuel", "jerk", "headway"):
        assert torch.isfinite(td["next", k]).all(), k
    tiny_rows = td["event"] == 1
    assert tiny_rows.any() and td["next", "truncated"][tiny_rows].all()  # a 2-step event ends after every step


# ------------------------------------------------------------ human replay reproduces the data
def _check_replay(es):
    rep = env_trajectories(es, human_policy(es), replay_env_cfg(CFG.env))
    m_env = metrics_of(rep, CFG.env)
    m_data = metrics_of(human_trajectories(es), CFG.env)
    assert torch.equal(rep["length"], es.length)
    for k in ("ttc_median", "headway_median", "jerk_median", "fuel_median", "fuel_mean", "headway_mean", "distance_km"):
        assert m_env[k] == pytest.approx(m_data[k], rel=2e-5), (
            k
        )  # the float32 env vs the float64 data: a median of float32 values, ~100 u32
    return m_env


def test_human_replay_reproduces_synthetic_data(synthetic_events):
    _check_replay(synthetic_events)


def test_human_replay_reproduces_paper_ground_truth(ngsim_pools):
    m = _check_replay(ngsim_pools["test"])
    assert round(m["headway_median"], 3) == 1.476 and round(m["ttc_median"], 3) == 4.625


# ------------------------------------------------------------ the env's config and widths
def test_env_fills_a_partial_config_from_the_dataclass(small):
    from eco_torchrl.params import EnvConfig

    full = CarFollowingEnv(small, CFG.reward, CFG.env, batch_size=2)
    part = CarFollowingEnv(small, CFG.reward, {"a_max": 3.0}, batch_size=2)
    none = CarFollowingEnv(small, CFG.reward, None)
    d = EnvConfig()
    for k in ("dt", "a_min", "a_emergency", "v_min", "gap_update", "fuel_a_min", "fuel_a_max"):
        assert getattr(part, k) == getattr(full, k) == getattr(none, k) == getattr(d, k), k
    assert part.a_max == 3.0 and none.a_max == d.a_max and part.action_spec.high.max().item() == 3.0
    assert none.batch_size[0] == d.num_envs  # batch_size None: env.num_envs
    with pytest.raises(ValueError, match="env.a_maxx"):
        CarFollowingEnv(small, CFG.reward, {"a_maxx": 3.0})


def test_env_yaml_sets_nothing_the_dataclass_owns():
    from dataclasses import asdict

    from omegaconf import OmegaConf

    from eco_torchrl.apps.config import CONF_DIR
    from eco_torchrl.params import EnvConfig

    assert not OmegaConf.load(f"{CONF_DIR}/env/default.yaml")  # comments only: EnvConfig is the one home
    assert OmegaConf.to_container(compose("config").env) == asdict(EnvConfig())


def test_observation_width_and_columns_come_from_the_env(small):
    env = CarFollowingEnv(small, CFG.reward, CFG.env, batch_size=len(small), mode="eval")
    assert env.obs_dim == CarFollowingEnv.OBS_DIM == len(CarFollowingEnv.OBS_KEYS)
    assert env.observation_spec_unbatched["observation"].shape == (env.obs_dim,)
    assert env.action_dim == CarFollowingEnv.ACTION_DIM == env.action_spec_unbatched.shape[-1]
    td = env.reset()
    assert td["observation"].shape[-1] == env.obs_dim
    for i, key in enumerate(CarFollowingEnv.OBS_KEYS):  # the columns are the events' own, in OBS_KEYS order
        assert torch.allclose(td["observation"][:, i], small.td[key][:, 0].float()), key


# ------------------------------------------------------------ the realised acceleration (issue 15)
def _standing(filtered: bool):
    """A follower at rest 30 m behind a stopped leader, told to brake at -2 m/s^2 for 20 steps."""
    T = 21
    v0 = 0.0 if filtered else 0.01  # at the floor (0 behind the filter, env.v_min without it)
    ev = np.stack([np.full(T, 30.0), np.full(T, v0), np.full(T, -v0), np.zeros(T)], 1)
    es = from_arrays([ev], ["standing"], "unit")
    env = CarFollowingEnv(
        es, CFG.reward, CFG.env, batch_size=1, mode="eval", record=True, dtype=torch.float64, safety_filter=filtered
    )
    brake = TensorDictModule(
        lambda obs: torch.full_like(obs[..., :1], -2.0), in_keys=["observation"], out_keys=["action"]
    )
    return env, env_trajectories(es, brake, CFG.env, env=env)


@pytest.mark.parametrize("filtered", [False, True])
def test_at_the_speed_floor_the_recorded_acceleration_is_zero_and_idle_fuel_counts(filtered):
    env, rec = _standing(filtered)
    L = int(rec["length"][0])
    assert L == 21
    floor = 0.0 if filtered else 0.01
    assert torch.all(rec["v"][0, :L] <= floor + 1e-12)
    # the car does not move: it realises no acceleration, whatever it is told
    assert torch.all(rec["accel"][0, : L - 1] == 0.0)
    assert torch.all(rec["accel_cmd"][0, : L - 1] == -2.0)
    m = metrics_of(rec, CFG.env)
    from eco_torchrl.physics import vt_micro_fuel_rate

    def f(a):
        return float(
            vt_micro_fuel_rate(
                torch.tensor([floor], dtype=torch.float64),  # noqa: E731
                torch.tensor([a], dtype=torch.float64),
            )
        )

    # VT-Micro's rate at rest with a = -2 would be lower (0.41 vs 0.44 mL/s): the idle rate is what counts
    assert f(-2.0) < f(0.0) - 0.02
    assert m["fuel_mean"] == pytest.approx(f(0.0), rel=1e-12)  # float64 VT-Micro at the same point, summed: n x u64
    assert m["jerk_median"] == 0.0 and m["jerk_mean"] == 0.0
    if filtered:
        assert m["emergency_brake_steps"] == 0


def test_reward_reads_the_realised_acceleration():
    """At the floor the reward's fuel and jerk terms are those of standing still (a = 0)."""
    from eco_torchrl.physics.reward import RewardParams, reward_terms

    env, rec = _standing(True)
    p = RewardParams.from_cfg(CFG.reward)
    from eco_torchrl.physics import vt_micro_fuel_rate

    z = torch.zeros(1, dtype=torch.float64)
    f = reward_terms(
        torch.tensor([math.inf], dtype=torch.float64),
        torch.tensor([math.inf], dtype=torch.float64),
        z,
        vt_micro_fuel_rate(z, z),
        p,
    )
    r_stand = float(sum(f.values()))
    assert torch.allclose(rec["reward"][0, 1:20], torch.full((19,), r_stand, dtype=torch.float64))


def test_realised_acceleration_is_the_command_off_the_floor(small):
    """Off the floor the realised acceleration is the command bit for bit (so metrics of ordinary driving
    do not move); the env's step output carries it as ``accel``."""
    g = torch.Generator().manual_seed(1)
    table = torch.rand(10, small.td["v"].shape[1], generator=g) * 2 - 1
    env = CarFollowingEnv(small, CFG.reward, CFG.env, batch_size=10, mode="eval", record=True)
    rec = env_trajectories(small, _table_policy(table), CFG.env, env=env)
    off = rec["v"][:, 1:] > 0.011
    step = torch.arange(rec["v"].shape[1] - 1)[None] < (rec["length"] - 1)[:, None]
    m = off & step
    assert m.sum() > 100
    assert torch.equal(rec["accel"][:, :-1][m], rec["accel_cmd"][:, :-1][m])


def test_far_starts_move_train_resets_behind_and_only_when_asked(small):
    base = CarFollowingEnv(small, CFG.reward, CFG.env, batch_size=64, mode="train", seed=3)
    cfg = dict(CFG.env, far_start_prob=1.0, far_start_gap=100.0)
    far = CarFollowingEnv(small, CFG.reward, cfg, batch_size=64, mode="train", seed=3)
    a, b = base.reset(), far.reset()
    assert torch.equal(a["event"], b["event"])  # the same events are drawn first
    s0 = base.init_state[a["event"]]
    sa, sb = a["observation"], b["observation"]
    assert torch.equal(sa, s0)
    assert torch.all(sb[:, 1] >= s0[:, 1]) and float((sb[:, 1] - s0[:, 1]).max()) > 50  # further behind
    assert torch.all(sb[:, 0] <= s0[:, 0] + 1e-6) and torch.all(sb[:, 0] >= 0)  # from rest to the record's speed
    assert torch.allclose(sb[:, 0] + sb[:, 2], s0[:, 0] + s0[:, 2], atol=1e-5)  # the same leader
    ev = CarFollowingEnv(small, CFG.reward, cfg, batch_size=10, mode="eval")
    assert torch.equal(ev.reset()["observation"], ev.init_state[:10])  # evaluation starts at the record


def test_bench_env_profile_measures_the_step_and_counts_recompiles(synthetic_events):
    """``python -m eco_torchrl.bench env --profile``, shortened: per batch size the eager step's wall, the
    physics' share of it, the aten ops it launches, and the compiled step's graphs after the warm-up: none,
    though events end and slots restart within the window."""
    from conftest import typed_config

    from eco_torchrl.bench import profile_env_step

    cfg = typed_config("evaluate", [])
    es = synthetic_events.subset(range(2))
    steps = int(es.length.max()) + 10
    (row,) = profile_env_step(es, cfg, sizes=(2,), steps=steps)
    assert row["B"] == 2 and row["eager_ms"] > 0 and row["compiled_ms"] > 0
    assert 0 < row["physics_share"] < 1 and row["aten_ops_per_step"] > 20
    assert row["graphs_in_warmup"] >= 1 and row["graphs_after_warmup"] == 0


def test_bench_env_drive_rows_rate_the_evaluation_loop(synthetic_events, capsys):
    """``python -m eco_torchrl.bench env``'s drive rows: IDM driving every event R times through
    ``CarFollowingEnv.drive`` (R replicas, as near each size as the events allow), its rate over the events'
    own steps, and the ratio to the step API's rate at the nearest batch size."""
    from conftest import typed_config

    from eco_torchrl.bench import bench_drive

    cfg = typed_config("evaluate", [])
    es = synthetic_events.subset(range(4))
    out = bench_drive(es, cfg, [("CarFollowingEnv", 8, 1000.0, float("nan"))], sizes=(8,))
    assert list(out) == [8] and out[8]["rate"] > 0
    assert out[8]["vs_step_api"] == pytest.approx(out[8]["rate"] / 1000.0)
    assert "drive (evaluation's loop, IDM), B=8:" in capsys.readouterr().out


def test_the_compiled_step_matches_eager_and_compiles_no_more_after_its_warm_up():
    """env.compile: the step and its partial resets under torch.compile give the eager step's numbers within
    float32's rounding (inductor fuses and reorders), the same dones, and no graph is compiled after the warm-up,
    though slots end their events and restart."""
    import torch._dynamo as dynamo

    es = generate_synthetic(24, seed=3)
    B, steps = 16, 400  # (events end: the partial resets are in the compiled step)
    before = dynamo.utils.counters["stats"]["unique_graphs"]
    envs = [CarFollowingEnv(es, CFG.reward, {**CFG.env, "compile": c}, batch_size=B, seed=0) for c in (False, True)]
    tds = [env.reset() for env in envs]
    actions = torch.rand(steps, B, 1, generator=torch.Generator().manual_seed(0)) * 3 - 1.5
    done = 0
    for i in range(steps):
        if i == 10:
            graphs = dynamo.utils.counters["stats"]["unique_graphs"]
        outs = []
        for j, env in enumerate(envs):
            tds[j]["action"] = actions[i]
            out, tds[j] = env.step_and_maybe_reset(tds[j])
            outs.append(out["next"])
        for key in ("observation", "reward", "fuel", "ttc", "headway"):
            torch.testing.assert_close(outs[1][key], outs[0][key], rtol=1e-5, atol=1e-4, msg=f"{key} at step {i}")
        assert torch.equal(outs[1]["done"], outs[0]["done"]), i
        done += int(outs[0]["done"].sum())
    assert done >= B  # slots restarted
    assert graphs > before  # the compiled env did compile its step
    assert dynamo.utils.counters["stats"]["unique_graphs"] == graphs  # once, in the warm-up
