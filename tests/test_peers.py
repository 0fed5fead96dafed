"""The env for other RL libraries (``env/gym.py``) and Stable-Baselines3 as a peer (``rl/peers.py``): the
adapters pass Gymnasium's and SB3's env checkers, step exactly as TorchRL's own step-then-reset, and an SB3
policy trained through them becomes a policy file of this package that acts as SB3's own actor."""

import re
import sys
import warnings

import numpy as np
import pytest
import torch
from conftest import SMALL, typed_config

pytest.importorskip("gymnasium", reason="the Gymnasium adapter needs gymnasium: pip install -e '.[peers]'")

from eco_torchrl.data import build_splits  # noqa: E402
from eco_torchrl.env import CarFollowingEnv  # noqa: E402
from eco_torchrl.env.gym import GymEnv, VectorEnv  # noqa: E402
from eco_torchrl.env.safety import SafetyFilter  # noqa: E402
from eco_torchrl.params import EnvConfig, SafetyParams  # noqa: E402

ADVICE = re.compile(r"symmetric and normalized|minimum value is -infinity|maximum value is infinity")
SMALL_RUN = [*SMALL, "data=synthetic", "episodes=12"]


def _env(events, batch: int, seed: int = 3):
    e = EnvConfig()
    env = CarFollowingEnv(events, None, e, batch_size=batch, mode="train", seed=seed, safety_filter=True)
    return env, SafetyFilter.of(SafetyParams(), e)


def test_the_gym_env_passes_gymnasiums_and_sb3s_checkers(synthetic_events):
    from gymnasium.utils.env_checker import check_env

    env = GymEnv(*_env(synthetic_events, 1))
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker", reason="pip install -e '.[peers]'")
    for check in (lambda: check_env(env, skip_render_check=True), lambda: sb3.check_env(env, warn=True)):
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            check()  # (an error raises)
        # only their advice for a space in other units than [-1, 1]: observations unbounded, actions in m/s^2
        assert all(ADVICE.search(str(w.message)) for w in seen), [str(w.message) for w in seen]
    obs, _ = env.reset(seed=5)
    ends = 0
    for _ in range(600):  # episodes end (the event's end: truncated) and the next reset starts another
        obs, reward, terminated, truncated, info = env.step(np.array([0.3], np.float32))
        assert obs.shape == (3,) and np.isfinite(obs).all() and isinstance(reward, float)
        if terminated or truncated:
            ends += 1
            obs, _ = env.reset()
    assert ends >= 2


def test_the_vector_env_steps_as_torchrls_step_and_maybe_reset(synthetic_events):
    """Every sub-env's observation, reward, end flags and last observation are TorchRL's own, bit for bit,
    over episodes that end and restart (the filter between: strong braking commands get lowered)."""
    B, steps = 6, 500
    gen = np.random.default_rng(0)
    actions = gen.uniform(-2, 2, (steps, B, 1)).astype(np.float32)
    env, filt = _env(synthetic_events, B)
    vec = VectorEnv(env, filt)
    assert vec.single_action_space.low[0] == -2.0 and vec.observation_space.shape == (B, 3)
    ref_env, ref_filt = _env(synthetic_events, B)
    obs, _ = vec.reset(seed=11)
    ref_env.set_seed(11)
    td = ref_env.reset()
    assert np.array_equal(obs, td["observation"].numpy())
    ended = 0
    for t in range(steps):
        obs, rew, term, trunc, info = vec.step(actions[t])
        td.set("action", torch.from_numpy(actions[t]))
        td = ref_filt(td)
        out, td = ref_env.step_and_maybe_reset(td)
        nxt = out["next"]
        done = (nxt["done"].reshape(-1)).numpy()
        assert np.array_equal(rew, nxt["reward"].reshape(-1).numpy().astype(np.float64))
        assert np.array_equal(term, nxt["terminated"].reshape(-1).numpy())
        assert np.array_equal(term | trunc, done)
        assert np.array_equal(obs, td["observation"].numpy())  # the next episode's first, where one ended
        assert np.array_equal(info["action_applied"], out["action"].numpy())
        if done.any():
            ended += int(done.sum())
            assert np.array_equal(info["_final_obs"], done)
            for i in np.flatnonzero(done):
                assert np.array_equal(info["final_obs"][i], nxt["observation"][i].numpy())
        else:
            assert "final_obs" not in info
    assert ended >= 10 and info["shield_active"].dtype == bool


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_an_sb3_policy_trained_through_the_adapter_is_a_policy_of_the_package(tmp_path, algo):
    """A short SB3 run through ``rl.peers`` (the run's budget and update-to-data ratio), exported: the package's
    ``load_policy`` gives SB3's deterministic action from the raw observation, and its rollout evaluates it."""
    pytest.importorskip("stable_baselines3", reason="SB3 as a peer: pip install -e '.[peers]'")
    from eco_torchrl.env.rollout import evaluate_policy, metrics_of
    from eco_torchrl.rl import peers
    from eco_torchrl.rl.builders import obs_stats
    from eco_torchrl.rl.policy import load_policy

    cfg = typed_config("config", SMALL_RUN)
    sp = build_splits(cfg.data)
    loc, scale = obs_stats(sp.train, cfg.env)
    model = peers.make_model(algo, peers.peer_env(cfg, sp.train, loc, scale), cfg)
    model.learn(total_timesteps=600)
    assert model._n_updates > 0 and model.num_timesteps >= 600
    peers.export_policy(model, algo, cfg, loc, scale, tmp_path / "policy.json", {"test": True})
    policy, trained = load_policy(tmp_path / "policy.json")
    assert trained.agent.algo == algo
    raw = torch.stack([torch.linspace(0.5, 30, 50), torch.linspace(2, 90, 50), torch.linspace(-4, 4, 50)], -1)
    normed = ((raw.clamp(max=torch.tensor([torch.inf, cfg.agent.obs_gap_max, torch.inf])) - loc) / scale).numpy()
    theirs, _ = model.predict(normed, deterministic=True)
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        mine = policy(TensorDict({"observation": raw}, [50]))["action"].numpy()
    assert np.allclose(mine, theirs, atol=1e-5), float(np.abs(mine - theirs).max())
    m = metrics_of(evaluate_policy(policy, sp.test, cfg.env, cfg.reward, cfg.safety), cfg.env)
    assert m["collisions"] == 0 and np.isfinite(m["fuel_mean"])


def test_an_unknown_peer_is_refused():
    pytest.importorskip("stable_baselines3", reason="SB3 as a peer: pip install -e '.[peers]'")
    from eco_torchrl.rl.peers import make_model

    with pytest.raises(ValueError, match="peer algo must be one of td3, sac, got 'ppo'"):
        make_model("ppo", None, typed_config("config", SMALL_RUN))


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
