"""The training loop: collect, extend, update, log, validate, over the builders of ``builders``
(env, agent, buffer, collector), with a ``Validator`` (validator.py: validation rows, score), the
``Checkpointer`` (checkpoint.py) and the ``RunWriter`` (episodes.csv, validation.json, Fig. 3)."""

from __future__ import annotations

import csv
import json
import math
import random
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from tqdm import tqdm

from ..data import Splits
from ..data.mixture import build_mixture
from ..env.safety import safety_params
from .builders import (
    REPLAY_KEYS,
    action_spec_of,
    anneal_exploration_,
    clip_grad_norms_,
    exploration_std,
    lr_factor,
    make_agent,
    make_buffer,
    make_collect_policy,
    make_collector,
    make_train_env,
    obs_stats,
)
from .checkpoint import Checkpointer, TrainingError, set_rng_state
from .validator import STRESS_VAL_KEYS, VAL_KEYS, Validator


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


@dataclass
class Progress:
    frames: int = 0
    updates: int = 0
    episodes: int = 0
    collisions: int = 0
    next_eval: int = 0
    best_score: float = -math.inf
    best_episode: int = -1
    stale_evals: int = 0  # validations since the best one (early_stop's patience)
    stopped_early: bool = False
    episode_log: list = field(default_factory=list)  # (episode, frames, reward_per_step, length, collision)
    val_log: list = field(default_factory=list)

    def state(self) -> dict:
        return {k: [list(e) for e in v] if k == "episode_log" else v for k, v in asdict(self).items()}


# ---------------------------------------------------------------- outputs
class RunWriter:
    """episodes.csv, validation.json and training_curve.png (the paper's Fig. 3) of a run dir."""

    def __init__(self, run_dir: Path):
        self.run_dir = Path(run_dir)

    def write(self, P: Progress) -> None:
        with open(self.run_dir / "episodes.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["episode", "frames", "reward_per_step", "length", "collision"])
            w.writerows(P.episode_log)
        (self.run_dir / "validation.json").write_text(json.dumps(P.val_log, indent=2))
        plot_training_curve(P.episode_log, self.run_dir / "training_curve.png")


def plot_training_curve(episode_log, path: Path, window: int = 50) -> None:
    """The paper's Fig. 3: rolling mean reward per step per episode, cumulative collisions."""
    import matplotlib  # lazy: matplotlib and its Agg backend only when a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib and its Agg backend only when a figure is drawn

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


# ---------------------------------------------------------------- the trainer
class Trainer:
    def __init__(self, cfg, splits: Splits, run_dir: Path, logger=None, config: dict | None = None):
        """``cfg``: the typed training config (``apps/config.py: TrainConfig``); ``config``: the same as
        plain data, saved in every checkpoint (default: ``cfg`` as a dict)."""
        self.cfg, self.splits, self.run_dir, self.logger = cfg, splits, Path(run_dir), logger
        a = cfg.agent
        seed_everything(cfg.seed)
        self.timing = {"startup": 0.0, "collect": 0.0, "extend_log": 0.0, "update": 0.0, "validate": 0.0,
                       "checkpoint": 0.0}
        t0 = time.perf_counter()
        self.safety = safety_params(cfg.safety)
        train, weights, self.mixture = splits.train, None, None
        if cfg.data.mixture:
            self.mixture = build_mixture(cfg.data.mixture, splits.train, float(cfg.env.dt), float(cfg.env.a_emergency))
            train, weights = self.mixture.events, self.mixture.weights
            print(f"[eco_torchrl] training mixture: {self.mixture.describe()}")
        # the normalisation: the data's training events' (default), or every event of the mixture
        self.loc, self.scale = obs_stats(train if a.obs_norm_on == "mixture" else splits.train, cfg.env)
        self.env = make_train_env(train, cfg, self.loc, self.scale, seed=cfg.seed, shielded=self.safety is not None,
                                  weights=weights)
        self.base_env = self.env.base_env
        self.action_spec = action_spec_of(cfg.env)
        # the expected episode length under the training distribution (uniform, or the mixture's weights)
        mean_steps = (float(train.length.float().mean()) - 1 if weights is None
                      else float((weights * (train.length.double() - 1)).sum()))
        self.frame_budget = int(cfg.episodes * mean_steps)
        self.agent = make_agent(cfg, self.env, self.action_spec, self.frame_budget)
        self.policy, self._warmup = make_collect_policy(self.agent, self.action_spec, self.safety, cfg.env)
        self.buffer = make_buffer(a)
        self.progress = Progress(next_eval=cfg.eval_interval)
        self.validator = Validator(splits.val, cfg, self.safety, self.agent, self.loc, self.scale, a.gamma)
        self.checkpointer = Checkpointer(self.run_dir, self.agent, self.buffer, self.base_env, extra={
            "obs_loc": self.loc, "obs_scale": self.scale, "config": config if config is not None else asdict(cfg),
            "data": splits.data, "split": splits.split})
        self.writer = RunWriter(self.run_dir)
        self.stop_requested = False  # set by a signal handler (apps/train.py): stop at the end of the batch
        self._collector, self._resumed = None, None
        self.timing["startup"] += time.perf_counter() - t0

    # the loop ------------------------------------------------------------------
    def train(self, progress_bar: bool = True) -> Progress:
        cfg, a, P = self.cfg, self.cfg.agent, self.progress
        if P.episodes >= cfg.episodes or P.stopped_early:
            return P
        warm = max(0, a.warmup_frames - P.frames)
        if self._warmup is not None:  # behind the filter the warm-up is the policy's own switch
            self._warmup.active, warm = warm > 0, 0
        collector = self._collector = make_collector(self.env, self.policy, a, warm)
        if self._resumed is not None:  # continue the episodes in flight exactly where the checkpoint left them
            self._restore_rollout(collector, self._resumed)
            self._resumed = None
        bar = self._bar(progress_bar)
        t_start, f0 = time.perf_counter(), P.frames
        losses = {}
        try:
            t = time.perf_counter()
            for batch in collector:                                        # collect
                self.timing["collect"] += time.perf_counter() - t
                t = time.perf_counter()
                P.frames += batch.numel()
                self._record_episodes(batch, bar)
                self.buffer.extend(self.replay_batch(batch))              # extend
                if self._warmup is not None:
                    self._warmup.active = P.frames < -(-a.warmup_frames // a.frames_per_batch) * a.frames_per_batch
                self.timing["extend_log"] += time.perf_counter() - t
                t = time.perf_counter()
                if P.frames >= a.warmup_frames:                            # update
                    batches = self.buffer.sample(a.batch_size * a.updates_per_batch).reshape(a.updates_per_batch, -1)
                    for i in range(a.updates_per_batch):
                        losses = self.update(batches[i])
                self.timing["update"] += time.perf_counter() - t
                t = time.perf_counter()
                anneal_exploration_(self.agent.explore, batch.numel())
                fps = (P.frames - f0) / max(1e-9, time.perf_counter() - t_start)
                self._log({**{f"train/{k}": v for k, v in losses.items()}, "train/fps": fps,             # log
                           "train/noise_std": exploration_std(self.agent.explore, batch),
                           "train/lr_factor": self._lr_factor(), "train/cumulative_collisions": P.collisions,
                           "train/episodes": P.episodes}, P.frames)
                if bar is not None:
                    bar.set_postfix(frames=P.frames, upd=P.updates, fps=f"{fps:,.0f}", coll=P.collisions, refresh=False)
                self.timing["extend_log"] += time.perf_counter() - t
                if P.episodes >= P.next_eval or P.episodes >= cfg.episodes:
                    self.evaluate_and_checkpoint()                         # evaluate
                if P.episodes >= cfg.episodes or P.stopped_early:
                    break
                if self.stop_requested:  # a signal (apps/train.py): save everything at this batch boundary
                    self.save("last", with_buffer=True)
                    break
                t = time.perf_counter()
        finally:
            collector.shutdown()
            if bar is not None:
                bar.close()
        return P

    def update(self, sample=None) -> dict:
        """One gradient step of every loss on one batch (default: sampled now; the loop draws the
        batches of all ``updates_per_batch`` steps at once: the same uniform draws, one gather),
        the actor and the target networks every ``actor_delay`` steps (TD3's delayed policy updates)."""
        ag, a, P = self.agent, self.cfg.agent, self.progress
        out = ag.loss_fn(self.buffer.sample(a.batch_size) if sample is None else sample)
        step_actor = P.updates % ag.actor_delay == 0
        keys = ag.critic_keys() + (("loss_actor",) if step_actor else ())
        total = sum(out.get(k) for k in keys)
        if not torch.isfinite(total):
            raise TrainingError(f"non-finite loss at update {P.updates} "
                                f"({', '.join(f'{k} {out.get(k).item()}' for k in keys)}); "
                                f"last good checkpoint kept in {self.run_dir}")
        f = self._lr_factor()
        for g, lr in zip(ag.optimizer.param_groups, ag.base_lrs):
            g["lr"] = lr * f
        ag.optimizer.zero_grad(set_to_none=True)  # a group without gradients (TD3's actor) is not stepped
        total.backward()  # only the losses: DDPGLoss' pred_value is not detached (see the stack notes)
        if a.grad_clip > 0:  # each network by its own norm, as torch.nn.utils.clip_grad_norm_
            clip_grad_norms_([g["params"] for g in ag.optimizer.param_groups], a.grad_clip)
        ag.optimizer.step()
        if step_actor:
            ag.target_updater.step()
            if ag.swa is not None and P.frames >= a.swa_start * self.frame_budget and P.updates % a.swa_every == 0:
                ag.swa.update_parameters(ag.actor)
        P.updates += 1
        return {k: out.get(k).detach() for k in keys}

    def _lr_factor(self) -> float:
        a = self.cfg.agent
        return lr_factor(a.lr_schedule, self.progress.frames / max(1, self.frame_budget), a.lr_end)

    # validation, checkpoints ------------------------------------------------------
    def evaluate_and_checkpoint(self) -> None:
        P, cfg = self.progress, self.cfg
        t = time.perf_counter()
        m = self.validator()
        self.timing["validate"] += time.perf_counter() - t
        for k in ("fuel_per_km_ml", "fuel_mean", "collisions"):
            if not math.isfinite(float(m[k])):
                raise TrainingError(f"non-finite validation metric {k}; last good checkpoint kept in {self.run_dir}")
        P.val_log.append({"episode": P.episodes, "frames": P.frames, **{k: m[k] for k in VAL_KEYS},
                          **{k: m[k] for k in STRESS_VAL_KEYS if k in m},
                          **{k: v for k, v in m.items() if k.startswith(("target_", "online_"))}})
        self._log({f"val/{k}": v for k, v in P.val_log[-1].items()
                   if k not in ("episode", "frames") and not isinstance(v, dict)}, P.frames)
        improved = m["score"] > P.best_score
        if improved:
            P.best_score, P.best_episode, P.stale_evals = m["score"], P.episodes, 0
        else:
            P.stale_evals += 1
        patience = cfg.early_stop
        if patience and P.stale_evals >= patience:
            P.stopped_early = True
            print(f"[eco_torchrl] early stop at episode {P.episodes}: no better validation score in {patience} "
                  f"validations (best {P.best_score:.4f} at episode {P.best_episode})")
        while P.next_eval <= P.episodes:
            P.next_eval += cfg.eval_interval
        t = time.perf_counter()
        if improved:
            self.save("best")
        self.save("last", with_buffer=True)
        self.writer.write(P)
        self.timing["checkpoint"] += time.perf_counter() - t

    def save(self, name: str, with_buffer: bool = False) -> Path:
        """``<name>.pt``; ``last`` also holds the rollout in flight (the env's episodes and the collector's
        carried step), so that a resumed run continues exactly (at a batch boundary, where it is saved)."""
        rollout = self.rollout_state() if name == "last" else None
        return self.checkpointer.save(name, self.progress.state(), with_buffer=with_buffer, rollout=rollout)

    def load(self, path: Path, with_buffer: bool = True) -> None:
        s = self.checkpointer.load(path, with_buffer=with_buffer)
        self.agent.target_updater.refresh()
        self.progress = Progress(**s["progress"])
        self.loc, self.scale = s["obs_loc"], s["obs_scale"]
        self._resumed = s  # its rollout and RNG states are put back once train() has built its collector

    def rollout_state(self) -> dict | None:
        """The episodes in flight: the env's per-slot state and the collector's carried tensordict."""
        if self._collector is None:
            return None
        carrier = self._collector._carrier  # TorchRL keeps the next step's input here (no public accessor)
        return {"env": self.base_env.dynamic_state(), "carrier": carrier.clone().to_dict()}

    def _restore_rollout(self, collector, s: dict) -> None:
        r = s.get("rollout")
        if r:
            self.base_env.set_dynamic_state(r["env"])
            saved = TensorDict(r["carrier"], batch_size=collector._carrier.batch_size)
            collector._carrier.update(saved)
        set_rng_state(s["rng"], self.base_env)  # building the collector reset the env and drew from the RNGs

    def write_curves(self) -> None:
        self.writer.write(self.progress)

    # bookkeeping -------------------------------------------------------------------
    def _record_episodes(self, batch, bar) -> None:
        P = self.progress
        done = batch["next", "done"].squeeze(-1)
        if not done.any():
            return
        ret = batch["next", "episode_reward"].squeeze(-1)[done]
        steps = batch["next", "step_count"].squeeze(-1)[done]
        coll = batch["next", "collision"].squeeze(-1)[done]
        rps = []
        for r, s, c in zip(ret.tolist(), steps.tolist(), coll.tolist()):
            P.episodes += 1
            P.collisions += int(c)
            P.episode_log.append((P.episodes, P.frames, r / max(1, s), int(s), int(c)))
            rps.append(r / max(1, s))
        # one logger call per batch: the mean over the episodes that ended in it (episodes.csv has each)
        self._log({"episode/reward_per_step": sum(rps) / len(rps), "episode/length": float(steps.float().mean())},
                  P.episodes)
        if bar is not None:
            bar.update(min(P.episodes, self.cfg.episodes) - bar.n)

    def replay_batch(self, batch):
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

    def _bar(self, progress_bar: bool):
        if not progress_bar:
            return None

        return tqdm(total=self.cfg.episodes, initial=self.progress.episodes, desc="episodes", unit="ep",
                    dynamic_ncols=True, mininterval=1.0 if sys.stderr.isatty() else 15.0)

    def _log(self, values: dict, step: int) -> None:
        if self.logger is not None:
            finite = {k: float(v) for k, v in values.items() if v is not None and math.isfinite(float(v))}
            if finite:
                self.logger.log_metrics(finite, step=step)  # one call (wandb: one payload)
