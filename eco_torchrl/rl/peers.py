"""Stable-Baselines3 as a peer on the same env: its TD3 and SAC trained through the Gymnasium adapter
(``env.gym.VectorEnv``) on a run's training events, behind the same safety filter, with the run's frame
budget, update-to-data ratio, replay, batch, networks, discount and Polyak rate; then exported as a policy
file of this package (``policy.write_policy``), which every tool evaluates as it does its own checkpoints
(``python evaluate.py checkpoint=<run dir>/policy.json``).

What SB3 keeps of its own (a user's choice of the library, unchanged): its learning rates, its TD3 noise
(Gaussian, 0.1 of the half range, the zoo's), its SAC entropy tuning. The safety filter is part of its
environment, so its replay holds the commands it gave (the project's default stores the applied
accelerations: ``safety.buffer_action=applied``). ``pip install eco_torchrl[peers]``."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise, VectorizedActionNoise
from stable_baselines3.common.vec_env import VecEnv, VecMonitor
from torch import nn

from ..env.gym import VectorEnv
from ..env.safety import SafetyFilter, filter_params
from ..params import AgentConfig
from .builders import action_spec_of, frame_budget, make_actor, make_train_env, obs_stats
from .policy import write_policy
from .population import StackedLinear


def _td3_noise(venv) -> dict:
    """TD3's exploration: Gaussian, 0.1 of the half range (the RL zoo's), one draw per env."""
    d = venv.action_space.shape[-1]
    return {"action_noise": VectorizedActionNoise(NormalActionNoise(np.zeros(d), 0.1 * np.ones(d)), venv.num_envs)}


def _td3_layers(actor) -> list:
    """TD3's actor: its ``mu`` MLP (tanh output)."""
    return [m for m in actor.mu if isinstance(m, nn.Linear)]


def _sac_layers(actor) -> list:
    """SAC's actor: the latent layers, then the mean and log-std heads as one layer of 2 x action outputs
    (the tanh-normal actor's loc, then its scale's input)."""
    head = nn.Linear(actor.mu.in_features, 2 * actor.mu.out_features)
    with torch.no_grad():
        head.weight.copy_(torch.cat([actor.mu.weight, actor.log_std.weight]))
        head.bias.copy_(torch.cat([actor.mu.bias, actor.log_std.bias]))
    return [m for m in actor.latent_pi if isinstance(m, nn.Linear)] + [head]


# the peers: SB3's class, its extra settings, its actor's layers in the order of this package's actor
PEERS = {"td3": (TD3, _td3_noise, _td3_layers), "sac": (SAC, lambda venv: {}, _sac_layers)}


class SB3VecEnv(VecEnv):
    """A Gymnasium ``VectorEnv`` of this package (SAME_STEP autoreset) as SB3's ``VecEnv``: ``dones`` for
    terminated or truncated, ``infos[i]["terminal_observation"]`` and ``"TimeLimit.truncated"`` (SB3
    bootstraps a truncated episode from its last observation)."""

    def __init__(self, venv: VectorEnv):
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions = None

    def reset(self):
        seeds = [s for s in self._seeds if s is not None]
        obs, _ = self.venv.reset(seed=seeds[0] if seeds else None)
        self._reset_seeds()
        return obs

    def step_async(self, actions) -> None:
        self._actions = actions

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        dones = terminated | truncated
        infos = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            infos[i] = {"terminal_observation": info["final_obs"][i], "TimeLimit.truncated": bool(truncated[i])}
        return obs, reward.astype(np.float32), dones, infos

    def close(self) -> None:
        return None

    def get_attr(self, attr_name, indices=None):
        return [getattr(self.venv, attr_name, None)] * len(self._get_indices(indices))

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        raise NotImplementedError("SB3VecEnv steps one batched env: it has no sub-env objects")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._get_indices(indices))


def peer_env(cfg, train, loc, scale) -> VecEnv:
    """The run's training env (``make_train_env``: its events, normalisation, seed, reward) behind its
    safety filter, as SB3 steps it (episode returns and lengths logged by ``VecMonitor``)."""
    safety = filter_params(cfg.safety)
    env = make_train_env(train, cfg, loc, scale, seed=int(cfg.seed), safety_filter=safety is not None)
    filt = None if safety is None else SafetyFilter.of(safety, cfg.env)
    return VecMonitor(SB3VecEnv(VectorEnv(env, filt, safety.penalty if safety is not None else 0.0)))


def make_model(algo: str, venv: VecEnv, cfg):
    """SB3's ``algo`` with the run's budget-related settings (see the module's doc)."""
    if algo not in PEERS:
        raise ValueError(f"peer algo must be one of {', '.join(PEERS)}, got {algo!r}")
    a, n = cfg.agent, venv.num_envs
    if a.frames_per_batch % n:
        raise ValueError(f"agent.frames_per_batch ({a.frames_per_batch}) must be a multiple of env.num_envs ({n})")
    kw = dict(
        buffer_size=int(a.buffer_size),
        learning_starts=int(a.warmup_frames),
        batch_size=int(a.batch_size),
        tau=float(a.tau),
        gamma=float(a.gamma),
        train_freq=(a.frames_per_batch // n, "step"),
        gradient_steps=int(a.updates_per_batch),
        policy_kwargs={"net_arch": {"pi": list(a.actor_hidden), "qf": list(a.critic_hidden)}},
        seed=int(cfg.seed),
        device="cpu",
        verbose=0,
    )
    cls, extra, _ = PEERS[algo]
    return cls("MlpPolicy", venv, **kw, **extra(venv))


class _Progress(BaseCallback):
    """A line every ``every`` frames: frames, episodes' mean return, frames per second."""

    def __init__(self, total: int, every: int, log):
        super().__init__()
        self.total, self.every, self.log, self.next, self.t0 = total, every, log, every, time.perf_counter()

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next:
            self.next += self.every
            buf = self.model.ep_info_buffer
            ret = np.mean([e["r"] for e in buf]) if buf else float("nan")
            fps = self.num_timesteps / max(time.perf_counter() - self.t0, 1e-9)
            self.log(f"  {self.num_timesteps:,}/{self.total:,} frames, return {ret:.2f}, {fps:,.0f} frames/s")
        return True


def export_policy(model, algo: str, cfg, loc, scale, out: Path, about: dict) -> Path:
    """SB3's actor as this package's policy file: its layers copied into ``make_actor``'s of the same
    widths (TD3: the deterministic tanh actor; SAC: the tanh-normal one, its mean head first, its log-std
    head as the scale's input), the run's normalisation; evaluated deterministically (tanh of the mean)."""
    linears = PEERS[algo][2](model.actor)
    a = cfg.agent
    agent = AgentConfig(algo=algo, actor_hidden=list(a.actor_hidden), obs_gap_max=a.obs_gap_max, obs_norm=a.obs_norm)
    mine = make_actor(agent, int(loc.shape[-1]), action_spec_of(cfg.env), 1)
    layers = [m for m in mine.modules() if isinstance(m, StackedLinear)]
    if [tuple(m.weight.shape[1:]) for m in layers] != [tuple(m.weight.shape) for m in linears]:
        raise ValueError("the SB3 actor's layers are not the widths of agent.actor_hidden")
    with torch.no_grad():
        for m, lin in zip(layers, linears):
            m.weight.copy_(lin.weight.unsqueeze(0))
            m.bias.copy_(lin.bias.unsqueeze(0))
    env = dataclasses.asdict(cfg.env)
    agent_doc = {f: getattr(agent, f) for f in ("algo", "actor_hidden", "obs_norm", "obs_gap_max")}
    return write_policy(out, agent_doc, env, loc, scale, mine.state_dict(), about)


def train_peer(cfg, splits, algo: str, out_dir: str | Path, frames: int | None = None, log=print) -> dict:
    """SB3's ``algo`` trained on ``splits.train`` for ``frames`` (default: the run's frame budget, ``cfg``
    the typed training config), its policy written to ``out_dir/policy.json``; returns what it did (frames,
    updates, wall s)."""
    torch.manual_seed(int(cfg.seed))
    loc, scale = obs_stats(splits.train, cfg.env)
    venv = peer_env(cfg, splits.train, loc, scale)
    model = make_model(algo, venv, cfg)
    total = int(frames) if frames is not None else frame_budget(cfg.episodes, splits.train)
    log(f"[eco_torchrl] SB3 {algo.upper()}: {total:,} frames on {len(splits.train)} training events")
    t0 = time.perf_counter()
    model.learn(total_timesteps=total, callback=_Progress(total, max(total // 10, 1), log))
    wall = time.perf_counter() - t0
    info = {
        "peer": f"sb3_{algo}",
        "frames": int(model.num_timesteps),
        "updates": int(model._n_updates),
        "wall_s": round(wall, 1),
    }
    about = {"trained_by": f"stable-baselines3 {algo.upper()} (eco_torchrl.rl.peers)", "seed": int(cfg.seed), **info}
    export_policy(model, algo, cfg, loc, scale, Path(out_dir) / "policy.json", about)
    return info
