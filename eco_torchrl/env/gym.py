"""The env for other RL libraries: a batched TorchRL env of this package as a Gymnasium vector env
(``VectorEnv``: the batch's B slots are its B sub-envs, stepped as one batch) and as a single Gymnasium
env (``GymEnv``, a batch of one), behind the safety filter when one is given.

- Observations are float32 numpy arrays of what the wrapped env's ``observation`` holds (the training
  env of ``rl.builders.make_train_env``: the gap range and the normalisation already applied); actions
  are accelerations in m/s^2 within the env's action bounds.
- The safety filter (``env.safety.SafetyFilter``) is part of the environment here: it reads the raw
  ``state``, may lower the command (down to ``env.a_emergency``), and the env steps with the applied
  acceleration; ``infos`` carry it (``action_applied``, ``shield_active``, ``emergency_brake``).
  ``penalty`` > 0 costs each intervention as the project's training does (``safety.penalty``).
- Autoreset is Gymnasium's ``SAME_STEP``: a slot whose episode ended returns the first observation of
  its next episode, and its last one is ``infos["final_obs"][i]`` (mask ``infos["_final_obs"]``), as
  ``step_and_maybe_reset`` of TorchRL gives them (``terminated``: a collision; ``truncated``: the
  event's end).

Gymnasium is optional (``pip install eco_torchrl[peers]``): importing this module needs it."""

from __future__ import annotations

import gymnasium
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from .safety import penalised_reward


class VectorEnv(gymnasium.vector.VectorEnv):
    """``env`` (a batched TorchRL env of this package, or a ``TransformedEnv`` of one, in train mode) as a
    Gymnasium vector env of ``env.batch_size[0]`` sub-envs; ``safety_filter``: a ``SafetyFilter`` between
    the action and the env (the env built with ``safety_filter=True``); ``penalty``: the reward's cost per
    m/s^2 the filter removes."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, env, safety_filter=None, penalty: float = 0.0):
        if len(env.batch_size) != 1:
            raise ValueError(f"VectorEnv wraps an env of one batch dim, got batch_size {tuple(env.batch_size)}")
        self.env, self.filter, self.penalty = env, safety_filter, float(penalty)
        self.num_envs = int(env.batch_size[0])
        width = int(env.observation_spec["observation"].shape[-1])
        space = env.action_spec_unbatched.space
        self.single_observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (width,), np.float32)
        self.single_action_space = gymnasium.spaces.Box(
            space.low.cpu().numpy().astype(np.float32), space.high.cpu().numpy().astype(np.float32), dtype=np.float32
        )
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._td = None

    def reset(self, *, seed: int | list | None = None, options: dict | None = None):
        """Every slot starts an episode; ``seed``: the env's event draws restart from it (one seed: the
        batch is one stream; a list must hold one value)."""
        if isinstance(seed, (list, tuple)):
            if len(set(seed)) != 1:
                raise ValueError("VectorEnv.reset: the batch draws from one stream, give one seed")
            seed = seed[0]
        if seed is not None:
            self.env.set_seed(int(seed))
        self._td = self.env.reset()
        return self._numpy(self._td.get("observation")), {}

    def step(self, actions):
        if self._td is None:
            raise RuntimeError("VectorEnv.step before reset")
        td = self._td
        a = torch.as_tensor(np.asarray(actions, dtype=np.float32), device=td.device).reshape(self.num_envs, -1)
        td.set("action", a)
        if self.filter is not None:
            td = self.filter(td)
        out, self._td = self.env.step_and_maybe_reset(td)
        nxt = out.get("next")
        reward = nxt.get("reward")
        if self.filter is not None and self.penalty > 0:
            reward = penalised_reward(reward, td.get("action_policy"), td.get("action"), self.penalty)
        terminated = nxt.get("terminated").reshape(-1)
        truncated = nxt.get("truncated").reshape(-1) & ~terminated
        done = (terminated | truncated).cpu().numpy()
        infos = {"action_applied": self._numpy(td.get("action"))}
        if self.filter is not None:
            infos["shield_active"] = td.get("shield_active").reshape(-1).cpu().numpy()
            infos["emergency_brake"] = td.get("emergency_brake").reshape(-1).cpu().numpy()
        if done.any():
            last = self._numpy(nxt.get("observation"))
            final = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                final[i] = last[i]
            infos["final_obs"], infos["_final_obs"] = final, done
        return (
            self._numpy(self._td.get("observation")),
            reward.reshape(-1).cpu().numpy().astype(np.float64),
            terminated.cpu().numpy(),
            truncated.cpu().numpy(),
            infos,
        )

    @staticmethod
    def _numpy(x: torch.Tensor) -> np.ndarray:
        return x.detach().cpu().numpy().astype(np.float32, copy=True)


class GymEnv(gymnasium.Env):
    """One slot of ``env`` (built with a batch of one) as a Gymnasium env: ``step`` returns the episode's
    last observation when it ends, ``reset`` starts the next episode (a new event draw)."""

    metadata = {"render_modes": []}

    def __init__(self, env, safety_filter=None, penalty: float = 0.0):
        if int(env.batch_size.numel()) != 1:
            raise ValueError(f"GymEnv wraps an env of one slot, got batch_size {tuple(env.batch_size)}")
        self.vec = VectorEnv(env, safety_filter, penalty)
        self.observation_space = self.vec.single_observation_space
        self.action_space = self.vec.single_action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, info = self.vec.reset(seed=seed, options=options)
        return obs[0], info

    def step(self, action):
        obs, reward, terminated, truncated, infos = self.vec.step(np.asarray(action, dtype=np.float32)[None])
        info = {k: v[0] for k, v in infos.items() if k in ("action_applied", "shield_active", "emergency_brake")}
        last = infos["final_obs"][0] if "final_obs" in infos else obs[0]
        return last, float(reward[0]), bool(terminated[0]), bool(truncated[0]), info
