"""DDPG for EcoFollower from TorchRL's own parts: builders (env, actor, critic, exploration,
collector, replay buffer, loss) and the training loop with evaluation, checkpoints and resume."""

from __future__ import annotations

import csv
import json
import math
import os
import random
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, InitTracker, ObservationNorm, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, AdditiveGaussianModule, OrnsteinUhlenbeckProcessModule, TanhModule, ValueOperator
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from .data import EventSet, Splits
from .env import CarFollowingEnv
from .env.safety import safety_params, shield
from .evaluation import env_trajectories, eval_env, metrics_of, reward_per_step

REPLAY_KEYS = (
    "observation", "action", ("next", "observation"), ("next", "reward"),
    ("next", "done"), ("next", "terminated"), ("next", "truncated"),
)


class TrainingError(RuntimeError):
    """Training cannot go on (NaN/inf in losses or actions, bad checkpoint)."""


# ---------------------------------------------------------------- builders
def obs_stats(es: EventSet) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and std of (v, gap, rel) over every recorded step of ``es`` (the training events)."""
    td = es.td
    mask = torch.arange(td["v"].shape[1])[None] < es.length[:, None]
    x = torch.stack([td["v"][mask], td["gap"][mask], td["rel"][mask]], -1).float()
    return x.mean(0), x.std(0).clamp_min(1e-3)


def obs_norm(loc: torch.Tensor, scale: torch.Tensor) -> ObservationNorm:
    return ObservationNorm(loc=loc.clone(), scale=scale.clone(), in_keys=["observation"], standard_normal=True)


def make_train_env(es: EventSet, cfg: DictConfig, loc, scale, seed: int) -> TransformedEnv:
    base = CarFollowingEnv(es, cfg.reward, cfg.env, batch_size=cfg.env.num_envs, mode="train", seed=seed,
                           shielded=safety_params(cfg.get("safety")) is not None)
    transforms = [InitTracker(), StepCounter(), RewardSum()]
    if cfg.agent.obs_norm:
        transforms.append(obs_norm(loc, scale))
    return TransformedEnv(base, Compose(*transforms))


def make_actor(cfg: DictConfig, action_spec) -> TensorDictSequential:
    net = MLP(in_features=3, out_features=1, num_cells=list(cfg.agent.actor_hidden), activation_class=nn.ReLU)
    return TensorDictSequential(
        TensorDictModule(net, in_keys=["observation"], out_keys=["param"]),
        TanhModule(in_keys=["param"], out_keys=["action"], spec=action_spec),
    )


def make_critic(cfg: DictConfig) -> ValueOperator:
    net = MLP(in_features=4, out_features=1, num_cells=list(cfg.agent.critic_hidden), activation_class=nn.ReLU)
    return ValueOperator(net, in_keys=["observation", "action"])


def make_exploration(cfg: DictConfig, action_spec, anneal_frames: int):
    a = cfg.agent
    if a.noise == "ou":
        return OrnsteinUhlenbeckProcessModule(
            spec=action_spec, sigma=a.sigma_init, eps_init=1.0, eps_end=a.sigma_end / a.sigma_init,
            annealing_num_steps=max(1, anneal_frames), safe=True,
        )
    if a.noise == "gaussian":
        return AdditiveGaussianModule(
            spec=action_spec, sigma_init=a.sigma_init, sigma_end=a.sigma_end,
            annealing_num_steps=max(1, anneal_frames), safe=True,
        )
    raise ValueError(f"agent.noise must be 'ou' or 'gaussian', got {a.noise!r}")


def exploration_scale(module) -> float:
    if isinstance(module, OrnsteinUhlenbeckProcessModule):
        return float(module.eps) * module.ou.sigma
    return float(module.sigma)


class WarmupRandom(TensorDictModuleBase):
    """Uniform random actions in the spec while ``active``, else ``policy``. Used for the warm-up
    behind the safety filter: the collector's own ``init_random_frames`` would bypass it."""

    in_keys = ["observation"]
    out_keys = ["action"]

    def __init__(self, policy, action_spec):
        super().__init__()
        self.policy, self.spec, self.active = policy, action_spec, True

    def forward(self, td):
        if not self.active:
            return self.policy(td)
        td.set("action", self.spec.rand(td.batch_size))
        return td


def make_loss(cfg: DictConfig, actor, critic) -> tuple[DDPGLoss, SoftUpdate]:
    loss = DDPGLoss(actor, critic, delay_actor=True, delay_value=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.agent.gamma)
    return loss, SoftUpdate(loss, eps=1.0 - cfg.agent.tau)


def make_buffer(cfg: DictConfig) -> TensorDictReplayBuffer:
    return TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.agent.buffer_size), batch_size=cfg.agent.batch_size)


# ---------------------------------------------------------------- evaluation of a policy
@torch.no_grad()
def evaluate_policy(actor, es: EventSet, env_cfg, reward_cfg, loc=None, scale=None, safety=None) -> dict:
    """Deterministic policy over every event of ``es`` through the eval env (+ the training obs transform
    when ``loc``/``scale`` are given), behind the safety filter when ``safety`` is given."""
    base = eval_env(es, env_cfg, reward_cfg, shielded=safety is not None)
    env = TransformedEnv(base, obs_norm(loc, scale)) if loc is not None else base
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        return env_trajectories(es, actor, env_cfg, env=env, safety=safety)


def validation_score(m: dict, max_lag_pct: float = 1.0) -> float:
    """Model selection on the validation events (never the test set): the policy's own objective,
    the mean reward per step, among policies with no collision and at most ``max_lag_pct`` % less
    distance than the human drivers (each violation costs more than any reward difference)."""
    lag = max(0.0, -m["distance_gap_vs_human_pct"] - max_lag_pct)
    return m["reward_per_step"] - 100.0 * m["collisions"] - 10.0 * lag


# ---------------------------------------------------------------- state
@dataclass
class Progress:
    frames: int = 0
    updates: int = 0
    episodes: int = 0
    collisions: int = 0
    next_eval: int = 0
    best_score: float = -math.inf
    best_episode: int = -1
    episode_log: list = field(default_factory=list)  # (episode, frames, reward_per_step, length, collision)
    val_log: list = field(default_factory=list)


def _rng_state(env: CarFollowingEnv) -> dict:
    """Every RNG state as plain data (tensors, lists, numbers, strings): loadable with weights_only."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    return {"torch": torch.get_rng_state(), "env": env._rng.get_state(),
            "numpy": {"kind": str(kind), "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                      "has_gauss": int(has_gauss), "cached_gaussian": float(gauss)},
            "python": {"version": version, "internal": list(internal), "gauss_next": gauss_next}}


def _set_rng_state(s: dict, env: CarFollowingEnv) -> None:
    torch.set_rng_state(s["torch"])
    n, p = s["numpy"], s["python"]
    if isinstance(n, dict):
        n = (n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"])
    np.random.set_state(n)  # (a tuple: a checkpoint written before the states became plain data)
    if isinstance(p, dict):
        p = (p["version"], tuple(p["internal"]), p["gauss_next"])
    random.setstate(p)
    env._rng.set_state(s["env"])


def _atomic_save(obj, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


# What rebuilding a numpy array needs (no code of the file runs): checkpoints written before the
# RNG state became plain data hold numpy's RNG keys as an array.
_NUMPY_ARRAY_GLOBALS = [getattr(np, "_core", getattr(np, "core", None)).multiarray._reconstruct, np.ndarray, np.dtype,
                        type(np.dtype(np.uint32))]

# Checkpoints hold plain data only (tensors, dict/list/tuple, str, int, float, bool, None) and are
# read with torch.load(weights_only=True): a checkpoint from elsewhere cannot run code.
def load_checkpoint(path: str | Path) -> dict:
    """The state saved by ``Trainer.save``; a file that is not plain data (a pickled object, which
    could run code) or not a checkpoint at all is a ``TrainingError`` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise TrainingError(f"checkpoint not found: {path}")
    try:
        with torch.serialization.safe_globals(_NUMPY_ARRAY_GLOBALS):
            s = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        if "weights_only" in str(e) or "Unsupported global" in str(e) or "Weights only load failed" in str(e):
            glob = next((ln.strip() for ln in str(e).splitlines() if "Unsupported global" in ln), "")
            raise TrainingError(f"{path}: refused: the checkpoint holds pickled objects, not just tensors and plain "
                                f"data, and loading those could run code from the file ({glob or type(e).__name__}). "
                                f"eco_torchrl checkpoints never hold any: load only checkpoints written by train.py") from None
        raise TrainingError(f"{path}: unreadable checkpoint ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})") from None
    if not isinstance(s, dict) or not isinstance(s.get("config"), dict):
        raise TrainingError(f"{path}: not an eco_torchrl checkpoint (no saved config)")
    return s


BUFFER_FILES = (".json", ".memmap")  # what TorchRL's replay buffer dump holds once eco_torchrl has tidied it


def check_buffer_dir(bdir: Path) -> None:
    """Refuse a replay_buffer/ dir holding anything but JSON metadata and raw memmap arrays: TorchRL's
    loader unpickles ``prefetch.pkl`` and tensordict's pickle sidecars (code from the file) if present."""
    for f in sorted(Path(bdir).rglob("*")):
        if f.is_file() and f.suffix not in BUFFER_FILES:
            if f.name == "prefetch.pkl" and _empty_prefetch_state(f):
                continue  # written by runs before this check: TorchRL's empty prefetch state, plain data
            raise TrainingError(f"{f}: refused: a replay buffer holds only .json and .memmap files; "
                                f"this file could run code when loaded (pickle)")


def _empty_prefetch_state(f: Path) -> bool:
    """Whether ``f`` unpickles to plain data without importing anything (checked by a restricted
    unpickler, so nothing in the file runs)."""
    import io
    import pickle

    class _Plain(pickle.Unpickler):
        def find_class(self, module, name):
            raise pickle.UnpicklingError(f"{module}.{name}")

    try:
        obj = _Plain(io.BytesIO(f.read_bytes())).load()
    except Exception:
        return False
    return isinstance(obj, dict) and not obj.get("queue")


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


# ---------------------------------------------------------------- the loop
class Trainer:
    def __init__(self, cfg: DictConfig, splits: Splits, run_dir: Path, logger=None):
        self.cfg, self.splits, self.run_dir, self.logger = cfg, splits, Path(run_dir), logger
        a = cfg.agent
        seed_everything(cfg.seed)
        self.loc, self.scale = obs_stats(splits.train)
        self.env = make_train_env(splits.train, cfg, self.loc, self.scale, seed=cfg.seed)
        self.base_env = self.env.base_env
        spec = self.env.action_spec_unbatched
        mean_len = float(splits.train.length.float().mean())
        self.frame_budget = int(cfg.episodes * (mean_len - 1))
        self.actor = make_actor(cfg, spec)
        self.critic = make_critic(cfg)
        with torch.no_grad():  # materialise shapes
            td = self.env.fake_tensordict()
            self.critic(self.actor(td))
        self.explore = make_exploration(cfg, spec, int(a.anneal_frac * self.frame_budget))
        self.safety = safety_params(cfg.get("safety"))
        self.policy = TensorDictSequential(self.actor, self.explore)
        self._warmup = None
        if self.safety is not None:  # random warm-up actions go through the filter too
            self._warmup = WarmupRandom(self.policy, spec)
            self.policy = shield(self._warmup, self.safety, cfg.env)
        self.loss, self.target_updater = make_loss(cfg, self.actor, self.critic)
        self._actor_params = list(self.loss.actor_network_params.flatten_keys().values())
        self._critic_params = list(self.loss.value_network_params.flatten_keys().values())
        self.opt_actor = torch.optim.Adam(self._actor_params, lr=a.lr_actor)
        self.opt_critic = torch.optim.Adam(self._critic_params, lr=a.lr_critic)
        self.buffer = make_buffer(cfg)
        self.progress = Progress(next_eval=cfg.eval_interval)

    # -------------------------------------------------- checkpoints
    def state_dict(self) -> dict:
        return {
            "loss": self.loss.state_dict(),
            "actor": self.actor.state_dict(),
            "explore": self.explore.state_dict(),
            "opt_actor": self.opt_actor.state_dict(),
            "opt_critic": self.opt_critic.state_dict(),
            "progress": {k: [list(e) for e in v] if k == "episode_log" else v for k, v in self.progress.__dict__.items()},
            "rng": _rng_state(self.base_env),
            "obs_loc": self.loc, "obs_scale": self.scale,
            "config": OmegaConf.to_container(self.cfg, resolve=True),
            "data": self.splits.data, "split": self.splits.split,
        }

    def save(self, name: str, with_buffer: bool = False) -> Path:
        """Write ``<name>.pt`` atomically. With ``with_buffer`` the replay buffer is dumped to
        ``replay_buffer/`` first: a kill in between leaves last.pt one interval older than the
        buffer (harmless on resume), never a torn checkpoint."""
        if with_buffer:
            bdir, tmp = self.run_dir / "replay_buffer", self.run_dir / "replay_buffer.tmp"
            shutil.rmtree(tmp, ignore_errors=True)
            self.buffer.dumps(tmp)
            (tmp / "prefetch.pkl").unlink(missing_ok=True)  # a pickle (of no prefetch state here): never written
            shutil.rmtree(bdir, ignore_errors=True)
            os.replace(tmp, bdir)
        path = self.run_dir / f"{name}.pt"
        _atomic_save(self.state_dict(), path)
        return path

    def load(self, path: Path, with_buffer: bool = True) -> None:
        s = load_checkpoint(path)
        self.loss.load_state_dict(s["loss"])
        self.explore.load_state_dict(s["explore"])
        self.opt_actor.load_state_dict(s["opt_actor"])
        self.opt_critic.load_state_dict(s["opt_critic"])
        self.progress = Progress(**s["progress"])
        self.loc, self.scale = s["obs_loc"], s["obs_scale"]
        _set_rng_state(s["rng"], self.base_env)
        bdir = Path(path).parent / "replay_buffer"
        if with_buffer and bdir.exists():
            check_buffer_dir(bdir)
            self.buffer.loads(bdir)

    # -------------------------------------------------- evaluation + model selection
    def validate(self) -> dict:
        from .evaluation import model_trajectories
        from .physics.metrics import compare_to_reference

        es = self.splits.val
        if not hasattr(self, "_val_human"):
            self._val_human = metrics_of(model_trajectories("human", es, self.cfg.env, self.cfg.reward), self.cfg.env)
        traj = self.policy_trajectories(es)
        m = metrics_of(traj, self.cfg.env)
        m = compare_to_reference({"human": self._val_human, "ecofollower": m})["ecofollower"]
        m["reward_per_step"] = reward_per_step(traj)
        m["score"] = validation_score(m, self.cfg.select_max_lag_pct)
        return m

    def policy_trajectories(self, es: EventSet) -> dict:
        norm = (self.loc, self.scale) if self.cfg.agent.obs_norm else (None, None)
        return evaluate_policy(self.actor, es, self.cfg.env, self.cfg.reward, *norm, safety=self.safety)

    def _log(self, values: dict, step: int) -> None:
        if self.logger is not None:
            for k, v in values.items():
                if v is not None and math.isfinite(v):
                    self.logger.log_scalar(k, float(v), step=step)

    # -------------------------------------------------- main loop
    def train(self, progress_bar: bool = True) -> Progress:
        cfg, a, P = self.cfg, self.cfg.agent, self.progress
        if P.episodes >= cfg.episodes:
            return P
        warm = max(0, a.warmup_frames - P.frames)
        if self._warmup is not None:
            self._warmup.active, warm = warm > 0, 0
        collector = Collector(
            self.env, self.policy, frames_per_batch=a.frames_per_batch, total_frames=-1,
            init_random_frames=warm if warm > 0 else None,
        )
        bar = None
        if progress_bar:
            from tqdm import tqdm

            bar = tqdm(total=cfg.episodes, initial=P.episodes, desc="episodes", unit="ep", dynamic_ncols=True,
                       mininterval=1.0 if sys.stderr.isatty() else 15.0)
        t0, f0 = time.perf_counter(), P.frames
        loss_a = loss_v = float("nan")
        try:
            for batch in collector:
                n = batch.numel()
                P.frames += n
                self._record_episodes(batch, bar)
                self.buffer.extend(self._replay_batch(batch))
                if self._warmup is not None:
                    self._warmup.active = P.frames < -(-a.warmup_frames // a.frames_per_batch) * a.frames_per_batch
                if P.frames >= a.warmup_frames:
                    for _ in range(a.updates_per_batch):
                        loss_a, loss_v = self._update()
                self.explore.step(n)
                fps = (P.frames - f0) / max(1e-9, time.perf_counter() - t0)
                self._log({"train/loss_actor": loss_a, "train/loss_value": loss_v, "train/fps": fps,
                           "train/exploration_scale": exploration_scale(self.explore),
                           "train/cumulative_collisions": P.collisions, "train/episodes": P.episodes}, P.frames)
                if bar is not None:
                    bar.set_postfix(frames=P.frames, upd=P.updates, fps=f"{fps:,.0f}", coll=P.collisions, refresh=False)
                if P.episodes >= P.next_eval or P.episodes >= cfg.episodes:
                    self._evaluate_and_checkpoint()
                if P.episodes >= cfg.episodes:
                    break
        finally:
            collector.shutdown()
            if bar is not None:
                bar.close()
        return P

    def _record_episodes(self, batch, bar) -> None:
        P = self.progress
        done = batch["next", "done"].squeeze(-1)
        if not done.any():
            return
        ret = batch["next", "episode_reward"].squeeze(-1)[done]
        steps = batch["next", "step_count"].squeeze(-1)[done]
        coll = batch["next", "collision"].squeeze(-1)[done]
        for r, s, c in zip(ret.tolist(), steps.tolist(), coll.tolist()):
            P.episodes += 1
            P.collisions += int(c)
            P.episode_log.append((P.episodes, P.frames, r / max(1, s), int(s), int(c)))
            self._log({"episode/reward_per_step": r / max(1, s), "episode/length": s}, P.episodes)
        if bar is not None:
            bar.update(min(P.episodes, self.cfg.episodes) - bar.n)

    def _replay_batch(self, batch):
        """What the replay buffer stores. Behind the safety filter: the applied action (or the actor's
        own, ``safety.buffer_action=policy``), and the intervention penalty ``safety.penalty``."""
        flat = batch.reshape(-1)
        if self.safety is None or "action_policy" not in flat.keys():
            return flat.select(*REPLAY_KEYS)
        out = flat.select(*REPLAY_KEYS).clone(False)
        if self.safety.penalty > 0:
            out.set(("next", "reward"), out.get(("next", "reward"))
                    - self.safety.penalty * (flat.get("action_policy") - flat.get("action")).abs())
        if self.safety.buffer_action == "policy":
            out.set("action", flat.get("action_policy"))
        elif self.safety.buffer_action != "applied":
            raise ValueError(f"safety.buffer_action must be 'applied' or 'policy', got {self.safety.buffer_action!r}")
        return out

    def _update(self) -> tuple[float, float]:
        a = self.cfg.agent
        sample = self.buffer.sample()
        out = self.loss(sample)
        la, lv = out["loss_actor"], out["loss_value"]
        if not (torch.isfinite(la) and torch.isfinite(lv)):
            raise TrainingError(
                f"non-finite loss at update {self.progress.updates} (actor {la.item()}, value {lv.item()}); "
                f"last good checkpoint kept in {self.run_dir}"
            )
        # only the two losses: pred_value is not detached (see the stack notes)
        self.opt_actor.zero_grad(set_to_none=True)
        self.opt_critic.zero_grad(set_to_none=True)
        (la + lv).backward()
        if a.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(self._actor_params, a.grad_clip)
            torch.nn.utils.clip_grad_norm_(self._critic_params, a.grad_clip)
        self.opt_actor.step()
        self.opt_critic.step()
        self.target_updater.step()
        self.progress.updates += 1
        return la.item(), lv.item()

    def _evaluate_and_checkpoint(self) -> None:
        P = self.progress
        m = self.validate()
        for k in ("fuel_per_km_ml", "fuel_mean", "collisions"):
            if not math.isfinite(float(m[k])):
                raise TrainingError(f"non-finite validation metric {k}; last good checkpoint kept in {self.run_dir}")
        P.val_log.append({"episode": P.episodes, "frames": P.frames, **{k: m[k] for k in (
            "score", "reward_per_step", "fuel_mean", "fuel_per_km_ml", "fuel_saving_vs_human_pct", "headway_median",
            "jerk_median", "collisions", "distance_gap_vs_human_pct")}})
        self._log({f"val/{k}": v for k, v in P.val_log[-1].items() if k not in ("episode", "frames")}, P.frames)
        improved = m["score"] > P.best_score
        if improved:
            P.best_score, P.best_episode = m["score"], P.episodes
        while P.next_eval <= P.episodes:
            P.next_eval += self.cfg.eval_interval
        if improved:
            self.save("best")
        self.save("last", with_buffer=True)
        self.write_curves()

    # -------------------------------------------------- outputs
    def write_curves(self) -> None:
        P = self.progress
        with open(self.run_dir / "episodes.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["episode", "frames", "reward_per_step", "length", "collision"])
            w.writerows(P.episode_log)
        (self.run_dir / "validation.json").write_text(json.dumps(P.val_log, indent=2))
        plot_training_curve(P.episode_log, self.run_dir / "training_curve.png")


def plot_training_curve(episode_log, path: Path, window: int = 50) -> None:
    """The paper's Fig. 3: rolling mean reward per step per episode, cumulative collisions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not episode_log:
        return
    ep = np.array([e[0] for e in episode_log])
    r = np.array([e[2] for e in episode_log])
    c = np.cumsum([e[4] for e in episode_log])
    k = min(window, len(r))
    roll = np.convolve(r, np.ones(k) / k, mode="valid")
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(ep, r, color="0.8", lw=0.5, label="per episode")
    ax.plot(ep[k - 1:], roll, color="C0", label=f"rolling mean ({k})")
    ax.set_xlabel("episode")
    ax.set_ylabel("mean reward per step")
    ax2 = ax.twinx()
    ax2.plot(ep, c, color="C3", label="cumulative collisions")
    ax2.set_ylabel("cumulative collisions", color="C3")
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def load_actor(path: str | Path):
    """(actor, obs loc, obs scale, training config) from a checkpoint written by ``Trainer.save``
    (loc and scale are None when the policy was trained without observation normalisation)."""
    path = Path(path)
    if path.is_dir():
        path = path / "best.pt"
    s = load_checkpoint(path)
    tcfg = OmegaConf.create(s["config"])
    from torchrl.data import Bounded

    try:
        spec = Bounded(low=tcfg.env.a_min, high=tcfg.env.a_max, shape=(1,))
        actor = make_actor(tcfg, spec)
        with torch.no_grad():
            actor(_fake_obs())
        actor.load_state_dict(s["actor"])
    except Exception as e:  # a missing key, networks of another shape
        msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise TrainingError(f"{path}: not a policy checkpoint of eco_torchrl ({type(e).__name__}: {msg})") from None
    if not tcfg.agent.obs_norm:
        return actor, None, None, tcfg
    return actor, s["obs_loc"], s["obs_scale"], tcfg


def _fake_obs():
    from tensordict import TensorDict

    return TensorDict({"observation": torch.zeros(1, 3)}, batch_size=[1])
