import math

import numpy as np
import pytest
import torch

from eco_torchrl.apps.config import compose, load
from eco_torchrl.physics import (
    IDMParams,
    f_fuel,
    f_headway,
    f_jerk,
    f_ttc,
    idm_acceleration,
    jerk,
    simulate,
    step_kinematics,
    time_headway,
    ttc,
    vt_micro_fuel_rate,
)
from eco_torchrl.physics.fuel import VT_MICRO_NEG, VT_MICRO_POS
from eco_torchrl.physics.metrics import compare_to_reference, trajectory_metrics


def _vt_by_hand(v_ms, a_ms2):
    v, a = v_ms * 3.6, a_ms2 * 3.6
    K = VT_MICRO_POS if a >= 0 else VT_MICRO_NEG
    return 1000 * math.exp(sum(K[i][j] * v**i * a**j for i in range(4) for j in range(4)))


def test_vt_micro_idle_value():
    # exp(-7.73452) L/s at standstill
    assert vt_micro_fuel_rate(torch.tensor(0.0), torch.tensor(0.0)).item() == pytest.approx(
        1000 * math.exp(-7.73452), rel=1e-6
    )  # float32 exp: a few u32
    assert 1000 * math.exp(-7.73452) == pytest.approx(0.43746, rel=1e-4)  # the paper's 5 digits


@pytest.mark.parametrize("v,a", [(10.0, 0.0), (10.0, 1.0), (8.0, -1.0), (20.0, 2.5), (3.0, -0.4), (15.0, 0.3)])
def test_vt_micro_matches_hand_sum(v, a):
    got = vt_micro_fuel_rate(torch.tensor([v], dtype=torch.float64), torch.tensor([a], dtype=torch.float64)).item()
    assert got == pytest.approx(
        _vt_by_hand(v, a), rel=1e-10
    )  # float64 polynomial of 16 terms in another order, then exp


def test_vt_micro_clips_acceleration():
    v = torch.full((3,), 12.0, dtype=torch.float64)
    f = vt_micro_fuel_rate(v, torch.tensor([-5.0, -1.5, 4.0], dtype=torch.float64))
    assert f[0] == f[1]
    assert f[2].item() == pytest.approx(_vt_by_hand(12.0, 3.0))
    # cruising at 36 km/h burns more than idling, accelerating more than cruising
    assert _vt_by_hand(10, 0) > _vt_by_hand(0, 0) and _vt_by_hand(10, 1) > _vt_by_hand(10, 0)


def test_ttc_and_f_ttc():
    t = ttc(torch.tensor([10.0, 10.0, 10.0]), torch.tensor([-2.0, 0.0, 1.0]))
    assert t[0] == 5.0 and math.isinf(t[1]) and t[2] == -10.0
    f = f_ttc(torch.tensor([2.0, 4.0, 5.0, -1.0, 0.0]))
    assert f[0].item() == pytest.approx(math.log(0.5))
    assert f[1] == 0 and f[2] == 0 and f[3] == 0
    assert torch.isfinite(f).all() and f[4].item() == pytest.approx(math.log(0.01 / 4))


def test_headway_and_lognormal():
    from scipy.stats import lognorm

    h = time_headway(torch.tensor([15.0, 0.0]), torch.tensor([10.0, 0.0]))
    assert h[0] == 1.5
    x = torch.tensor([0.5, 1.135, 1.5, 3.0], dtype=torch.float64)
    got = f_headway(x, 0.4226, 0.5436)
    ref = lognorm.pdf(x.numpy(), s=0.5436, scale=math.exp(0.4226))
    np.testing.assert_allclose(got.numpy(), ref, rtol=1e-10)  # float64 torch vs scipy
    assert f_headway(torch.tensor([0.0, -1.0])).tolist() == [-1.0, -1.0]


def test_jerk_terms():
    j = jerk(torch.tensor(1.0), torch.tensor(0.5), 0.1)
    assert j.item() == pytest.approx(5.0)
    assert f_jerk(j).item() == pytest.approx(-25 / 3600)
    assert f_fuel(torch.tensor(2.0), scale=4.0).item() == -0.5


def test_step_kinematics_trapezoid():
    v, g, r = step_kinematics(
        torch.tensor(10.0), torch.tensor(20.0), torch.tensor(1.0), torch.tensor(2.0), torch.tensor(12.0), 0.1
    )
    assert v.item() == pytest.approx(10.2)
    assert r.item() == pytest.approx(1.8)
    assert g.item() == pytest.approx(20.0 + 0.05 * (1.0 + 1.8))
    v, _, _ = step_kinematics(
        torch.tensor(0.05), torch.tensor(5.0), torch.tensor(0.0), torch.tensor(-2.0), torch.tensor(0.0), 0.1, v_min=0.01
    )
    assert v.item() == pytest.approx(0.01)


def test_idm_acceleration_by_hand():
    p = IDMParams()
    v, gap, rel = 10.0, 15.0, -1.0
    s_star = p.s0 + v * p.T + v * 1.0 / (2 * math.sqrt(p.a * p.b))
    ref = p.a * (1 - (v / p.v0) ** p.delta - (s_star / gap) ** 2)
    got = idm_acceleration(torch.tensor(v), torch.tensor(gap), torch.tensor(rel), p).item()
    assert got == pytest.approx(ref, rel=1e-6)  # float32 pow/sqrt: a few u32
    # empty road, standing start: full acceleration
    assert idm_acceleration(torch.tensor(0.0), torch.tensor(1e6), torch.tensor(0.0), p).item() == pytest.approx(
        p.a, rel=1e-6
    )  # float32
    with pytest.raises(ValueError, match="^idm.T: must be > 0"):  # the config's check (apps/config.py: load)
        load(compose("evaluate", ["idm.T=0"]))


def test_idm_simulation_reaches_equilibrium_and_counts_collisions():
    p = IDMParams()
    T = 3000
    v_lead = torch.full((2, T), 10.0, dtype=torch.float64)
    length = torch.tensor([T, T // 2])
    out = simulate(
        torch.tensor([30.0, 30.0]),
        torch.tensor([10.0, 10.0]),
        v_lead,
        length,
        lambda v, g, r: idm_acceleration(v, g, r, p),
    )
    # steady state gap s_e with a*(1-(v/v0)^d-(s*/s)^2)=0, s* = s0 + vT
    s_e = (p.s0 + 10 * p.T) / math.sqrt(1 - (10 / p.v0) ** p.delta)
    assert out["gap"][0, -1].item() == pytest.approx(
        s_e, rel=1e-3
    )  # 300 s of relaxation towards s_e: the residual decays, not rounding
    assert out["v"][1, T // 2 :].eq(out["v"][1, T // 2 - 1]).all()  # frozen past its length
    assert not out["collided"].any()
    crash = simulate(
        torch.tensor([5.0]),
        torch.tensor([10.0]),
        v_lead[:1, :100],
        torch.tensor([100]),
        lambda v, g, r: torch.full_like(v, 2.0),
    )
    assert crash["collided"].tolist() == [True]


def test_trajectory_metrics_by_hand():
    # one event, 4 states at constant 10 m/s and constant gap 15 m, rel 0
    v = torch.full((1, 4), 10.0)
    gap = torch.full((1, 4), 15.0)
    rel = torch.zeros(1, 4)
    acc = torch.zeros(1, 4)
    m = trajectory_metrics(v, gap, rel, acc, torch.tensor([4]))
    assert m["headway_median"] == pytest.approx(1.5)
    assert m["jerk_median"] == 0.0
    assert m["fuel_mean"] == pytest.approx(_vt_by_hand(10, 0))
    assert m["distance_km"] == pytest.approx(3 * 0.1 * 10 / 1000)
    assert m["n_steps"] == 4 and m["collisions"] == 0
    pe = m["_per_event"]
    m2 = dict(m, _per_event=dict(pe, fuel_ml=pe["fuel_ml"] * 0.9))
    c = compare_to_reference({"human": m, "x": m2})
    assert c["x"]["fuel_saving_vs_human_pct"] == pytest.approx(10.0)
    assert c["x"]["fuel_per_km_saving_vs_human_pct"] == pytest.approx(10.0)
    assert c["human"]["fuel_saving_vs_human_pct"] == 0.0 and c["x"]["events_compared"] == 1


def test_headway_max_penalty():
    h = torch.tensor([1.0, 3.9, 4.1, 0.0], dtype=torch.float64)
    got = f_headway(h, 0.4226, 0.5436, h_max=4.0)
    assert got[2] == -1.0 and got[3] == -1.0 and got[0] > 0 and got[1] > 0
    assert torch.equal(f_headway(h[:2]), f_headway(h[:2], h_max=4.0))


def test_valid_mask_and_step_masks_by_hand():
    from eco_torchrl.data import from_arrays
    from eco_torchrl.physics import valid_mask
    from eco_torchrl.physics.metrics import step_masks

    length = torch.tensor([3, 1, 5, 0])
    m = valid_mask(length, 5)
    expect = torch.tensor([[t < L for t in range(5)] for L in length.tolist()])
    assert m.dtype == torch.bool and m.shape == (4, 5) and torch.equal(m, expect)
    state, step, jerk = step_masks(length, 5)
    assert torch.equal(state, expect)
    assert torch.equal(step, torch.tensor([[t < L - 1 for t in range(5)] for L in length.tolist()]))
    assert torch.equal(jerk, torch.tensor([[1 <= t < L - 1 for t in range(5)] for L in length.tolist()]))
    # EventSet.valid_mask is the same function over the events' lengths
    es = from_arrays([np.ones((L, 4)) * [10.0, 1.0, 0.0, 1.0] for L in (4, 7)], ["a", "b"], "test")
    assert torch.equal(es.valid_mask(), valid_mask(es.length, 7)) and es.valid_mask().sum() == 11


# ------------------------------------------------------------ issue 15: realised motion, stalls, catch-up
def test_realised_accel_by_hand():
    from eco_torchrl.physics import realised_accel, step_kinematics

    v = torch.tensor([0.0, 0.1, 5.0, 0.3])
    a = torch.tensor([-2.0, -2.0, -2.0, 1.5])
    v_n, _, _ = step_kinematics(v, torch.full_like(v, 20.0), torch.zeros_like(v), a, torch.zeros_like(v), 0.1, 0.0)
    r = realised_accel(v, a, v_n, 0.1)
    assert r[0] == 0.0  # held at the floor
    assert r[1] == pytest.approx(-1.0)  # stopped within the step: -0.1 m/s in 0.1 s
    assert r[2] == a[2] and r[3] == a[3]  # off the floor: the command, bit for bit


def test_idm_simulation_records_the_realised_acceleration():
    from eco_torchrl.physics import IDMParams, idm_acceleration, simulate

    T = 50
    v_lead = torch.zeros(1, T, dtype=torch.float64)  # a stopped leader 1 m ahead (< s0): IDM wants to brake
    out = simulate(
        torch.tensor([1.0], dtype=torch.float64),
        torch.tensor([0.0], dtype=torch.float64),
        v_lead,
        torch.tensor([T]),
        lambda v, g, r: idm_acceleration(v, g, r, IDMParams()),
        v_min=0.0,
        a_min=-2.0,
        a_max=2.0,
    )
    assert float(idm_acceleration(torch.tensor(0.0), torch.tensor(1.0), torch.tensor(0.0))) < 0
    assert torch.all(out["accel"][0, : T - 1] == 0.0) and torch.all(out["v"] == 0.0)


def test_stall_states_and_stalled_events_by_hand():
    from eco_torchrl.physics.metrics import STALL_MIN_S, run_lengths, stall_metrics, stall_states

    assert run_lengths(torch.tensor([[1, 1, 0, 1, 1, 1, 0]], dtype=torch.bool)).tolist() == [[1, 2, 0, 1, 2, 3, 0]]
    T, dt = 120, 0.1
    t = torch.arange(T, dtype=torch.float64)
    vl = torch.full((3, T), 10.0, dtype=torch.float64)
    v = torch.zeros(3, T, dtype=torch.float64)
    v[1] = 10.0  # follows at the leader's speed: never a stall
    v[2, 80:] = 10.0  # stands 8 s, then drives
    gap = 30.0 + 0.1 * torch.cumsum(vl - v, 1)
    rel = vl - v
    st = stall_states(v, gap, rel)
    assert st[0].all() and not st[1].any() and st[2, :80].all() and not st[2, 80:].any()
    # a car queued 5 m behind a leader that starts to creep is not stalled (the rule's gap + margin)
    assert not stall_states(torch.zeros(1), torch.tensor([5.0]), torch.tensor([1.5])).any()
    # a stopped leader never makes a stall
    assert not stall_states(torch.zeros(1), torch.tensor([50.0]), torch.tensor([0.0])).any()
    m = stall_metrics(v, gap, rel, torch.tensor([T, T, T]))
    assert m["stalled_events"] == 2 and m["stall_longest_s"] == pytest.approx(T * dt)
    assert m["_per_event"]["stalled"].tolist() == [True, False, True]
    assert m["stall_frac"] == pytest.approx((T + 80) / (3 * T))
    short = stall_metrics(v[2:, :40], gap[2:, :40], rel[2:, :40], torch.tensor([40]))  # a 4 s stall
    assert 4.0 < STALL_MIN_S and short["stalled_events"] == 0 and short["stall_s"] == pytest.approx(4.0)

    # distance vs the leader (a trajectory metric): the standing car loses all of it, the follower none
    def vs_leader(i):
        return trajectory_metrics(
            v[i : i + 1], gap[i : i + 1], rel[i : i + 1], torch.zeros(1, T, dtype=torch.float64), torch.tensor([T])
        )["distance_gap_vs_leader_pct"]

    assert vs_leader(1) == pytest.approx(0.0)
    assert vs_leader(0) == pytest.approx(-100.0)
    del t


def test_far_term_pays_for_catching_up():
    from eco_torchrl.physics.indicators import f_far

    h_max = 4.0
    # inside the headway band and queued behind a stopped leader: nothing
    assert float(f_far(torch.tensor(30.0), torch.tensor(10.0), h_max)) == 0.0
    assert float(f_far(torch.tensor(8.0), torch.tensor(0.0), h_max)) == 0.0
    # beyond it the penalty grows with the gap and shrinks with the speed: closing in always pays
    gaps = torch.tensor([60.0, 100.0, 200.0, 1000.0, 8000.0])
    f = f_far(gaps, torch.zeros(5), h_max)
    assert torch.all(f[1:] < f[:-1]) and float(f[0]) < 0
    assert float(f_far(torch.tensor(100.0), torch.tensor(10.0), h_max)) > float(
        f_far(torch.tensor(100.0), torch.tensor(0.0), h_max)
    )
    assert float(f_far(torch.tensor(1010.0), torch.tensor(0.0), h_max, 10.0, 50.0)) == pytest.approx(-math.log(21.0))
    assert torch.all(f_far(gaps, torch.zeros(5), math.inf) == 0)  # the paper's reward: no band, no term


def test_reward_without_far_weight_is_unchanged():
    from eco_torchrl.physics.reward import RewardParams, reward

    x = torch.tensor([2.0, 5.0])
    p0, p1 = RewardParams(w_far=0.0), RewardParams(w_far=1.0)
    args = (x, torch.tensor([1.5, 9.0]), x, x, torch.tensor([False, False]))
    gap, v = torch.tensor([15.0, 200.0]), torch.tensor([10.0, 2.0])
    assert torch.equal(reward(*args, p0), reward(*args, p0, gap=gap, v=v))
    r1 = reward(*args, p1, gap=gap, v=v)
    assert r1[0] == reward(*args, p0)[0] and r1[1] < reward(*args, p0)[1]
    with pytest.raises(ValueError, match="gap and speed"):
        reward(*args, p1)
    with pytest.raises(ValueError, match="headway_max"):
        load(compose("evaluate", ["reward.w_far=1", "reward.headway_max=inf"]))


def test_quantile_by_selection_is_torchs_to_the_last_bit():
    """physics/metrics.py: quantile (kthvalue, no full sort) gives torch.quantile's value exactly: its linear
    interpolation in the input's dtype, ties, infinities (inf - inf in the interpolation: NaN, as torch's),
    a NaN anywhere, one element, the ends."""
    from eco_torchrl.physics.metrics import quantile

    g = torch.Generator().manual_seed(1)
    for n in (1, 2, 3, 4, 11, 20, 1001, 4000):
        for trial in range(12):
            x = torch.randn(n, generator=g) * 10
            if trial % 3 == 0:
                x[::7] = float("inf")
            if trial % 4 == 1:
                x[::2] = float("inf")
            if trial % 5 == 2:
                x = x.round()
            if trial % 2:
                x = x.double()
            if trial == 7 and n > 3:
                x[1] = float("nan")
            for q in (0.0, 0.25, 0.5, 0.95, 1.0):
                want, got = float(torch.quantile(x, q)), quantile(x, q)
                assert got == want or (math.isnan(got) and math.isnan(want)), (n, trial, q, x.dtype, want, got)
    assert math.isnan(quantile(torch.zeros(0), 0.5))
