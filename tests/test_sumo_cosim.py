"""SUMO co-simulation (eco_torchrl.sumo.cosim) on tiny hand-made events; skipped without SUMO."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from eco_torchrl.physics.observation import ObsSpec

pytest.importorskip("libsumo", reason="SUMO (libsumo) not installed: pip install '.[sumo]'")

from conftest import ROOT  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from eco_torchrl.apps.config import compose  # noqa: E402
from eco_torchrl.data import from_arrays  # noqa: E402
from eco_torchrl.env import idm_policy  # noqa: E402
from eco_torchrl.env.rollout import env_trajectories, idm_trajectories, metrics_of  # noqa: E402
from eco_torchrl.params import (
    SUMO_STEP_METHODS,  # noqa: E402
    EnvConfig,  # noqa: E402
)
from eco_torchrl.physics import IDMParams  # noqa: E402
from eco_torchrl.sumo import cosim  # noqa: E402

try:
    cosim.sumo_tool("netconvert")
except cosim.SumoError as e:  # pragma: no cover - a partial SUMO install
    pytest.skip(f"SUMO tools missing: {e}", allow_module_level=True)

CFG = compose("sumo", ["data=synthetic"])
P = IDMParams(**CFG.idm)
DT = 0.1


def _event(T: int, v_lead_fn, gap0: float, v0: float) -> np.ndarray:
    """A (T, 4) event under the data convention gap[t+1] = gap[t] + dt rel[t+1]; the follower's
    recorded speed is a smooth ramp (only t = 0 matters to the simulators)."""
    t = np.arange(T) * DT
    vl = v_lead_fn(t)
    v = v0 + 0.2 * np.sin(t / 3.0)
    rel = vl - v
    gap = gap0 + DT * np.concatenate([[0.0], np.cumsum(rel[1:])])
    return np.stack([gap, v, rel, vl], -1)


@pytest.fixture(scope="module")
def smooth():
    """Three smooth events of different lengths: a slow wave, a braking lead, a steady lead."""
    arrs = [
        _event(120, lambda t: 9.0 + 1.5 * np.sin(2 * np.pi * t / 9.0), 14.0, 8.5),
        _event(80, lambda t: np.maximum(11.0 - 0.6 * t, 4.0), 20.0, 10.0),
        _event(60, lambda t: np.full_like(t, 7.0), 10.0, 7.0),
    ]
    return from_arrays(arrs, [f"smooth[{i}]" for i in range(3)], "handmade")


@pytest.mark.parametrize("method", SUMO_STEP_METHODS)
def test_leader_speed_is_imposed_and_lengths_kept(smooth, method):
    tr = cosim.cosimulate(smooth, CFG.env, P, method)
    assert torch.equal(tr["length"], smooth.length)
    assert cosim.lead_speed_error(tr) < 1e-9
    # the initial state is the record
    assert torch.allclose(
        tr["gap"][:, 0], smooth.td["gap"][:, 0], atol=1e-9
    )  # SUMO's positions in float64 metres: the gap is a difference of two
    assert torch.allclose(tr["v"][:, 0], smooth.td["v"][:, 0], atol=1e-12)  # float64 read back from SUMO


@pytest.mark.parametrize("method", SUMO_STEP_METHODS)
def test_sumo_idm_matches_project_idm_with_the_matching_update(smooth, method):
    """SUMO's IDM == the project's IDM to 1e-9 m under the matching gap update (ballistic <->
    trapezoid, Euler <-> forward); under the other update they differ by centimetres."""
    tr = cosim.cosimulate(smooth, CFG.env, P, method)
    match = cosim.MATCHING_GAP_UPDATE[method]
    other = "forward" if match == "trapezoid" else "trapezoid"
    same = cosim.trajectory_deviation(tr, idm_trajectories(smooth, P, OmegaConf.merge(CFG.env, {"gap_update": match})))
    diff = cosim.trajectory_deviation(tr, idm_trajectories(smooth, P, OmegaConf.merge(CFG.env, {"gap_update": other})))
    assert same["gap_abs_max"] < 1e-9 and same["speed_abs_max"] < 1e-9
    assert diff["gap_abs_max"] > 1e-3


def test_policy_command_is_applied(smooth):
    """A constant command a moves the follower's speed by exactly a*dt per step (speedMode 0), and
    the speed floor holds when the command would make it negative."""

    def accel(a):
        return lambda s, *_: torch.full((s.shape[0],), a, dtype=torch.float64)

    tr = cosim.cosimulate(smooth, CFG.env, P, "ballistic", controller=accel(0.5))
    dv = tr["v"][:, 1:] - tr["v"][:, :-1]
    valid = torch.arange(dv.shape[1])[None, :] < (tr["length"] - 1)[:, None]
    assert torch.allclose(dv[valid], torch.full_like(dv[valid], 0.5 * DT), atol=1e-9)  # SUMO's float64 speeds
    assert torch.all(tr["accel_cmd"][:, :-1][valid] == 0.5)
    assert torch.allclose(
        tr["accel"][:, :-1][valid], torch.full_like(dv[valid], 0.5), atol=1e-8
    )  # SUMO's float64 speeds / dt
    tr = cosim.cosimulate(smooth, CFG.env, P, "euler", controller=accel(-8.0), v_floor=0.0)
    assert float(tr["v"].min()) == 0.0 and bool((tr["v"][:, 15:50] == 0).all())
    # held at the floor the car realises 0, whatever it is told: what the metrics read
    assert bool((tr["accel"][:, 15:49] == 0).all()) and bool((tr["accel_cmd"][:, 15:49] == -8.0).all())


def test_policy_in_sumo_equals_policy_in_env(smooth):
    """A TensorDict policy (IDM on ``observation``) behind the safety filter, in SUMO (ballistic)
    and in the env (trapezoid): the same trajectories up to the env's float32."""
    from eco_torchrl.env.safety import filter_params

    safety = filter_params(CFG.safety)
    env_traj = env_trajectories(smooth, idm_policy(P), CFG.env, CFG.reward, safety=safety)
    control = cosim.policy_controller(idm_policy(P), safety, CFG.env)
    tr = cosim.cosimulate(smooth, CFG.env, P, "ballistic", controller=control, v_floor=0.0)
    d = cosim.trajectory_deviation(tr, env_traj)
    assert d["gap_abs_max"] < 1e-3 and d["speed_abs_max"] < 1e-4
    assert torch.equal(tr["length"], env_traj["length"])


def test_a_policy_of_a_richer_observation_sees_the_same_features_in_sumo(smooth):
    """A policy that reads the last acceleration, the leader's past speeds and its preview (env.obs): SUMO's
    co-simulation builds the same observation as the env (the preview from the leader SUMO replays), so
    the trajectories agree as for IDM."""
    import dataclasses

    from tensordict.nn import TensorDictModule

    from eco_torchrl.env.safety import filter_params

    obs = ("v", "gap", "rel", "accel", "lead_accel", "lead_speed_past", "lead_preview")

    class Net(torch.nn.Module):
        def forward(self, o):  # IDM, plus shares of the leader's acceleration, its past speed and its preview
            base = idm_policy(P).module(o[..., :3]).squeeze(-1)
            past = 0.01 * (o[..., 6] - o[..., 0])
            return (base + 0.3 * o[..., 4] - 0.1 * o[..., 3] + past + 0.2 * o[..., 8]).unsqueeze(-1)

    policy = TensorDictModule(Net(), in_keys=["observation"], out_keys=["action"])
    policy.obs_spec = ObsSpec(obs, 2, 1.0, 2)
    safety = filter_params(CFG.safety)
    env_cfg = dataclasses.replace(EnvConfig.merged(CFG.env), obs=list(obs), obs_past=2, preview_s=1.0, preview_points=2)
    env_traj = env_trajectories(smooth, policy, env_cfg, CFG.reward, safety=safety)
    tr = cosim.cosimulate(
        smooth, CFG.env, P, "ballistic", controller=cosim.policy_controller(policy, safety, CFG.env), v_floor=0.0
    )
    d = cosim.trajectory_deviation(tr, env_traj)
    assert d["gap_abs_max"] < 1e-3 and d["speed_abs_max"] < 1e-4


def test_deviation_of_identical_trajectories_is_zero(smooth):
    tr = idm_trajectories(smooth, P, CFG.env)
    d = cosim.trajectory_deviation(tr, tr)
    assert d["gap_abs_max"] == 0 and d["speed_abs_max"] == 0 and d["n_states"] == smooth.n_steps


def test_vtype_carries_the_project_idm():
    vt = cosim.follower_vtype(P, CFG.env)
    assert vt["carFollowModel"] == "IDM"
    assert math.isclose(float(vt["tau"]), P.T) and math.isclose(float(vt["minGap"]), P.s0)
    assert math.isclose(float(vt["desiredMaxSpeed"]), P.v0) and math.isclose(
        float(vt["emergencyDecel"]), -CFG.env.a_min
    )


def _cli(capsys, *args) -> tuple[int, str]:
    """``python -m eco_torchrl.sumo *args``, in-process (a subprocess spends 15 s importing torch here)."""
    from eco_torchrl.apps.sumo import main

    try:
        rc = main(list(args))
    except SystemExit as e:
        rc = e.code
    return rc, capsys.readouterr().err


def test_cli_idm_writes_metrics(tmp_path, capsys):
    rc, err = _cli(
        capsys, "idm", "data=synthetic", "data.n_events=20", "sumo.step_method=ballistic", f"hydra.run.dir={tmp_path}"
    )
    assert rc == 0, err
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert {"human", "idm", "idm (SUMO, ballistic)"} <= set(m["models"])
    dev = m["deviation"]["SUMO ballistic vs project IDM, gap_update=trapezoid"]
    assert dev["gap_abs_max"] < 1e-6
    assert (tmp_path / "table.md").is_file() and (tmp_path / "timing.json").is_file()


@pytest.mark.parametrize(
    "args,key",
    [
        (["drive"], "mode"),
        (["idm", "sumo.step_method=rk4"], "sumo.step_method"),
        (["policy"], "checkpoint"),
        (["policy", "checkpoint=/nonexistent/run"], "checkpoint"),
        (["idm", "sumo.nope=1"], ""),
        (["idm", "sumo.road_length=abc"], ""),
    ],
)
def test_cli_bad_input_is_one_line_exit_2(args, key, tmp_path, capsys):
    rc, err = _cli(capsys, *args, "data=synthetic", "data.n_events=20", f"hydra.run.dir={tmp_path}")
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {key}"), err
    assert not (tmp_path / "metrics.json").exists()


@pytest.mark.slow
def test_cli_subprocess_smoke():
    """The module runs as ``python -m eco_torchrl.sumo`` (usage, no work)."""
    p = subprocess.run(
        [sys.executable, "-m", "eco_torchrl.sumo", "--help"], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert p.returncode == 0 and "eco_torchrl.sumo idm" in p.stdout


def test_filtered_constant_policy_in_sumo_equals_env(smooth):
    """A policy that always commands +2 m/s^2 needs the safety filter on every event; in SUMO the
    filter acts at the same steps as in the env and the trajectories agree."""
    from tensordict.nn import TensorDictModule

    from eco_torchrl.env.safety import filter_params

    class Full(torch.nn.Module):
        def forward(self, obs):
            return torch.full_like(obs[..., :1], 2.0)

    policy = TensorDictModule(Full(), in_keys=["observation"], out_keys=["action"])
    safety = filter_params(CFG.safety)
    env_traj = env_trajectories(smooth, policy, CFG.env, CFG.reward, safety=safety)
    tr = cosim.cosimulate(
        smooth, CFG.env, P, "ballistic", v_floor=0.0, controller=cosim.policy_controller(policy, safety, CFG.env)
    )
    m_sumo, m_env = metrics_of(tr, CFG.env), metrics_of(env_traj, CFG.env)
    assert m_sumo["shield_active_frac"] > 0.05
    for k in ("shield_active_frac", "emergency_brake_steps"):
        assert m_sumo[k] == m_env[k], k
    d = cosim.trajectory_deviation(tr, env_traj)
    assert d["gap_abs_max"] < 1e-3 and d["speed_abs_max"] < 1e-4
    valid = torch.arange(tr["gap"].shape[1])[None, :] < tr["length"][:, None]
    assert float(tr["gap"][valid].min()) > 0


def test_traci_backend_gives_the_same_trajectories(smooth):
    """TraCI (a SUMO process over a socket) and libsumo (in-process) run the same scenario."""
    pytest.importorskip("traci", reason="traci not installed")
    one = smooth.subset([0])
    a = cosim.cosimulate(one, CFG.env, P, "ballistic", use_libsumo=True)
    b = cosim.cosimulate(one, CFG.env, P, "ballistic", use_libsumo=False)
    assert cosim.trajectory_deviation(a, b)["gap_abs_max"] == 0.0


def test_lead_jumps_are_refused():
    arr = _event(60, lambda t: np.full_like(t, 8.0), 15.0, 8.0)
    arr[30:, 0] -= 6.0  # a cut-in: the gap drops by 6 m at step 30
    es = from_arrays([arr], ["cut_in"], "handmade")
    assert es.has_lead_jumps
    with pytest.raises(cosim.SumoError, match="lead jumps"):
        cosim.cosimulate(es, CFG.env, P, "ballistic")


def test_cli_is_deterministic(tmp_path, capsys):
    """Two runs of the same command write the same metrics.json (SUMO has no randomness here)."""
    outs = []
    for k in range(2):
        rc, err = _cli(
            capsys,
            "idm",
            "data=synthetic",
            "data.n_events=10",
            "sumo.step_method=euler",
            f"hydra.run.dir={tmp_path / str(k)}",
        )
        assert rc == 0, err
        outs.append((tmp_path / str(k) / "metrics.json").read_text())
    assert outs[0] == outs[1]


@pytest.mark.parametrize("method", SUMO_STEP_METHODS)
def test_the_drivers_behind_in_sumo_are_the_envs(smooth, method):
    """SUMO's IDM drivers behind the follower (platoon.pattern='av human*3' in SUMO) are the project's
    drivers behind the same follower trajectory (physics/platoon.py) under the matching update: to
    1e-9, float64 both ways (SUMO's positions are float64 metres)."""
    from eco_torchrl.params import PlatoonParams
    from eco_torchrl.physics.platoon import simulate_behind

    drv = IDMParams(a=1.0, b=1.5, T=1.2)
    tr = cosim.cosimulate(smooth, CFG.env, P, method, behind=(3, drv, 8.0))
    b = simulate_behind(tr["v"], tr["length"], 3, PlatoonParams(b_max=8.0), drv, DT, cosim.MATCHING_GAP_UPDATE[method])
    m = torch.arange(tr["v"].shape[1])[None, None] < tr["length"][:, None, None]
    m = m.expand_as(b["v"])
    assert (tr["behind_v"][m] - b["v"][m]).abs().max() < 1e-9
    assert (tr["behind_gap"][m] - b["gap"][m]).abs().max() < 1e-9
    assert tr["behind_gap"][m].min() > 0
