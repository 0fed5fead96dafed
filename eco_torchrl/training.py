"""The training loop: collect, extend, update, log, validate, over the builders of ``builders``
(env, agent, buffer, collector), with a ``Validator`` (validation rows, score, best tracking),
the ``Checkpointer`` (checkpoint.py) and the ``RunWriter`` (episodes.csv, validation.json, Fig. 3)."""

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
from omegaconf import DictConfig, OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type

from .builders import (REPLAY_KEYS, action_spec_of, anneal_exploration_, clip_grad_norms_, exploration_std, lr_factor, make_agent, make_buffer,
                       gap_range_of, make_collect_policy, make_collector, make_policy, make_train_env, obs_stats, observe)
from .checkpoint import Checkpointer, TrainingError, check_buffer_dir, load_checkpoint  # noqa: F401 (re-exports)
from .data import EventSet, Splits
from .env.safety import safety_params
from .evaluation import evaluate_policy, metrics_of, model_trajectories, reward_per_step
from .physics.metrics import compare_to_reference, step_masks


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def validation_score(m: dict, max_lag_pct: float = 1.0, stress_penalty: float = 100.0) -> float:
    """Model selection on the validation events (never the test set): the policy's own objective,
    the mean reward per step, among policies with no collision, no stalled event and at most
    ``max_lag_pct`` % less distance than the human drivers (each violation costs more than any reward
    difference), and, with validation stress scenarios (``val_stress``), none of them stalled or
    collided avoidably (``stress_penalty`` each)."""
    lag = max(0.0, -m["distance_gap_vs_human_pct"] - max_lag_pct)
    stress = m.get("stress_stalled", 0) + m.get("stress_avoidable_collisions", 0)
    return (m["reward_per_step"] - 100.0 * (m["collisions"] + m.get("stalled_events", 0)) - 10.0 * lag
            - stress_penalty * stress)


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


# ---------------------------------------------------------------- validation
VAL_KEYS = ("score", "reward_per_step", "fuel_mean", "fuel_per_km_ml", "fuel_saving_vs_human_pct", "headway_median",
            "jerk_median", "collisions", "distance_gap_vs_human_pct", "stall_frac", "stalled_events",
            "distance_gap_vs_leader_pct", "q_bias", "q_return")
STRESS_VAL_KEYS = ("stress_stalled", "stress_avoidable_collisions", "stress_collisions", "stress_stall_frac",
                   "stress_fuel_per_km_ml", "stress_emergency_brake_frac", "stress_distance_gap_vs_leader_pct",
                   "stress_stalled_by_family")


class StressValidation:
    """The validation scenarios of ``val_stress``: ``n_per_family`` scenarios of each family, seeded
    ``[val_stress.seed, family index]`` (the stress suite evaluates seeds 0, 1, 2, ...: these are never
    among them), driven as one env batch; stalled scenarios, avoidable collisions, fuel per km."""

    def __init__(self, vcfg, env_cfg, reward_cfg, safety):
        from .data import from_arrays
        from .stress.scenarios import FAMILIES, build_arrays, check_families, sample

        self.env_cfg, self.reward_cfg, self.safety = env_cfg, reward_cfg, safety
        names = check_families(vcfg.families)
        steps = int(round(float(vcfg.max_s) / float(env_cfg.dt))) + 1
        arrays, self.family = [], []
        for name in names:
            fam = FAMILIES[name]
            seed = [int(vcfg.seed), list(FAMILIES).index(name)]
            arrs = build_arrays(fam, sample(fam, int(vcfg.n_per_family), seed), float(env_cfg.dt),
                                float(env_cfg.a_emergency), seed + [1])
            arrays += [a[:steps] for a in arrs]
            self.family += [name] * len(arrs)
        self.es = from_arrays(arrays, [f"val_stress:{f}[{i}]" for i, f in enumerate(self.family)],
                              f"val_stress(seed={int(vcfg.seed)})")
        c = OmegaConf.create(OmegaConf.to_container(env_cfg, resolve=True))
        c.eval_batch = len(self.es)
        self.env_cfg = c

    def __call__(self, policy) -> dict:
        from .physics.avoidability import classify_collisions

        traj = evaluate_policy(policy, self.es, self.env_cfg, self.reward_cfg, safety=self.safety)
        m = metrics_of(traj, self.env_cfg)
        e = self.env_cfg
        cls = classify_collisions(traj["v"], traj["gap"], traj["rel"], traj["length"], self.es.length,
                                  self.es.td["v_lead"], self.es.td["lead_jump"], float(e.a_emergency), float(e.dt),
                                  str(e.gap_update))
        stalled = m["_per_event"]["stalled"]
        by_fam = {}
        for f, st in zip(self.family, stalled.tolist()):
            by_fam[f] = by_fam.get(f, 0) + int(st)
        _, step_m, _ = step_masks(traj["length"], traj["v"].shape[1])
        eb = float(traj["emergency_brake"][step_m].double().mean()) if "emergency_brake" in traj else None
        return {"stress_stalled": int(stalled.sum()), "stress_avoidable_collisions": int(cls["avoidable"].sum()),
                "stress_collisions": int(cls["collided"].sum()), "stress_stall_frac": m["stall_frac"],
                "stress_fuel_per_km_ml": m["fuel_per_km_ml"], "stress_emergency_brake_frac": eb,
                "stress_distance_gap_vs_leader_pct": m["distance_gap_vs_leader_pct"],
                "stress_stalled_by_family": by_fam}


class Validator:
    """The deterministic policy on the validation events: Table-1 metrics against the validation
    humans, the reward per step, the selection score, and the critic's bias (mean Q(s, a) minus
    the discounted return that followed, bootstrapped at the event end as in training)."""

    def __init__(self, es: EventSet, cfg: DictConfig, safety, agent, loc, scale, gamma: float):
        self.es, self.cfg, self.safety, self.agent, self.gamma = es, cfg, safety, agent, gamma
        self.loc, self.scale = (loc, scale) if cfg.agent.obs_norm else (None, None)
        self.gap_max = gap_range_of(cfg.agent)
        self.human = metrics_of(model_trajectories("human", es, cfg.env, cfg.reward), cfg.env)
        vs = cfg.get("val_stress")
        self.stress = StressValidation(vs, cfg.env, cfg.reward, safety) if vs is not None and vs.n_per_family else None
        self.stress_penalty = float(vs.penalty) if vs is not None else 100.0

    def __call__(self) -> dict:
        """The exported actor's rows (``agent.export_actor``), with its critic bias; with
        ``agent.validate_both`` also the score, reward and fuel saving of the online actor (or, when
        the online actor is exported, of its Polyak-averaged target copy)."""
        ag = self.agent
        with ag.exported():
            main = self.evaluate()
            main["q_bias"], main["q_return"] = self.critic_bias(main.pop("traj"))
        if not self.cfg.agent.validate_both:
            return main
        if ag.export != "online":
            other, tag = self.evaluate(), "online"
        elif ag.has_target_actor():
            with ag.loss.target_actor_network_params.to_module(ag.actor):
                other, tag = self.evaluate(), "target"
        else:
            return main
        main.update({f"{tag}_{k}": other[k] for k in ("score", "reward_per_step", "fuel_saving_vs_human_pct")})
        return main

    def evaluate(self) -> dict:
        policy = make_policy(self.agent.actor, self.loc, self.scale, self.gap_max)
        traj = evaluate_policy(policy, self.es, self.cfg.env, self.cfg.reward, safety=self.safety)
        m = compare_to_reference({"human": self.human, "policy": metrics_of(traj, self.cfg.env)})["policy"]
        m["reward_per_step"] = reward_per_step(traj)
        if self.stress is not None:
            m.update(self.stress(policy))
        m["score"] = validation_score(m, self.cfg.select_max_lag_pct, self.stress_penalty)
        m["traj"] = traj
        return m

    @torch.no_grad()
    def critic_bias(self, traj: dict) -> tuple[float, float]:
        """(mean of Q(s_t, a_t) - G_t, mean G_t) over every validation step, where G_t is the
        discounted return of the recorded rewards plus gamma^k Q(s_end, pi(s_end)) at the end."""
        from tensordict import TensorDict

        # the critic is trained on the applied command (the replay buffer's ``action``), not the realised one
        v, gap, rel, r, L = (traj[k] for k in ("v", "gap", "rel", "reward", "length"))
        a = traj["accel_cmd"] if "accel_cmd" in traj else traj["accel"]
        N, T = v.shape
        obs = observe(torch.stack([v, gap, rel], -1).float(), self.gap_max)  # what the critic was trained on
        if self.loc is not None:
            obs = (obs - self.loc) / self.scale
        q = self.q_values(obs.reshape(-1, obs.shape[-1]), a.reshape(-1, 1).float()).reshape(N, T)
        last = (L - 1).clamp_min(0)
        s_end = obs[torch.arange(N), last]
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            a_end = self.agent.actor(TensorDict({"observation": s_end}, [N])).get("action")
        g = self.q_values(s_end, a_end)  # bootstrap at the event end (truncation, as the training target)
        G = torch.zeros(N, T)
        for t in range(T - 2, -1, -1):
            step = t <= L - 2
            g = torch.where(step, r[:, t].float() + self.gamma * g, g)
            G[:, t] = g
        mask = torch.arange(T)[None] < (L - 1)[:, None]
        return float((q - G)[mask].mean()), float(G[mask].mean())

    def q_values(self, obs, act) -> torch.Tensor:
        from tensordict import TensorDict

        loss = self.agent.loss
        if self.agent.algo == "ddpg":
            net, params = loss.value_network, loss.value_network_params
        else:  # the first of the twin critics
            net, params = loss.qvalue_network, loss.qvalue_network_params[0]
        td = TensorDict({"observation": obs, "action": act}, [obs.shape[0]])
        with params.to_module(net):
            return net(td).get("state_action_value").squeeze(-1)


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


# ---------------------------------------------------------------- the trainer
class Trainer:
    def __init__(self, cfg: DictConfig, splits: Splits, run_dir: Path, logger=None):
        self.cfg, self.splits, self.run_dir, self.logger = cfg, splits, Path(run_dir), logger
        a = cfg.agent
        seed_everything(cfg.seed)
        self.timing = {"startup": 0.0, "collect": 0.0, "extend_log": 0.0, "update": 0.0, "validate": 0.0,
                       "checkpoint": 0.0}
        t0 = time.perf_counter()
        self.safety = safety_params(cfg.get("safety"))
        self.loc, self.scale = obs_stats(splits.train)
        self.env = make_train_env(splits.train, cfg, self.loc, self.scale, seed=cfg.seed, shielded=self.safety is not None)
        self.base_env = self.env.base_env
        self.action_spec = action_spec_of(cfg.env)
        self.frame_budget = int(cfg.episodes * (float(splits.train.length.float().mean()) - 1))
        self.agent = make_agent(cfg, self.env, self.action_spec, self.frame_budget)
        self.policy, self._warmup = make_collect_policy(self.agent, self.action_spec, self.safety, cfg.env)
        self.buffer = make_buffer(a)
        self.progress = Progress(next_eval=cfg.eval_interval)
        self.validator = Validator(splits.val, cfg, self.safety, self.agent, self.loc, self.scale, a.gamma)
        self.checkpointer = Checkpointer(self.run_dir, self.agent, self.buffer, self.base_env, extra={
            "obs_loc": self.loc, "obs_scale": self.scale, "config": OmegaConf.to_container(cfg, resolve=True),
            "data": splits.data, "split": splits.split})
        self.writer = RunWriter(self.run_dir)
        self.timing["startup"] += time.perf_counter() - t0

    # the loop ------------------------------------------------------------------
    def train(self, progress_bar: bool = True) -> Progress:
        cfg, a, P = self.cfg, self.cfg.agent, self.progress
        if P.episodes >= cfg.episodes or P.stopped_early:
            return P
        warm = max(0, a.warmup_frames - P.frames)
        if self._warmup is not None:  # behind the filter the warm-up is the policy's own switch
            self._warmup.active, warm = warm > 0, 0
        collector = make_collector(self.env, self.policy, a, warm)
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
                self.buffer.extend(self._replay_batch(batch))              # extend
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
        patience = cfg.get("early_stop", 0) or 0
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
        return self.checkpointer.save(name, self.progress.state(), with_buffer=with_buffer)

    def load(self, path: Path, with_buffer: bool = True) -> None:
        s = self.checkpointer.load(path, with_buffer=with_buffer)
        self.agent.target_updater.refresh()
        self.progress = Progress(**s["progress"])
        self.loc, self.scale = s["obs_loc"], s["obs_scale"]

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

    def _bar(self, progress_bar: bool):
        if not progress_bar:
            return None
        from tqdm import tqdm

        return tqdm(total=self.cfg.episodes, initial=self.progress.episodes, desc="episodes", unit="ep",
                    dynamic_ncols=True, mininterval=1.0 if sys.stderr.isatty() else 15.0)

    def _log(self, values: dict, step: int) -> None:
        if self.logger is not None:
            finite = {k: float(v) for k, v in values.items() if v is not None and math.isfinite(float(v))}
            if finite:
                self.logger.log_metrics(finite, step=step)  # one call (wandb: one payload)
