"""The training loop: collect, extend, update, log, validate, over the builders of ``builders``
(env, agent, buffer, collector), with a ``Validator`` (validator.py: validation rows, score), the
``Checkpointer`` (checkpoint.py) and the ``RunWriter`` (episodes.csv, validation.json, Fig. 3)."""

from __future__ import annotations

import copy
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
from ..env.safety import filter_params
from ..params import resolve_device
from ..physics.observation import ObsSpec
from ..physics.platoon import humans_behind
from .builders import (
    action_spec_of,
    anneal_exploration_,
    exploration_std,
    lr_factor,
    make_agent,
    make_buffer,
    make_collect_policy,
    make_collector,
    make_train_env,
    obs_stats,
    observe,
    replay_keys,
)
from .checkpoint import Checkpointer, TrainingError, atomic_save, set_rng_state
from .clock import Clock
from .demonstrations import (
    bc_factor,
    bc_term,
    demo_fraction,
    mix_demonstrations,
    oracle_demonstrations,
    oracle_transitions,
    pretrain_actor,
)
from .population import member_batch, member_state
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

    def write(self, prog: Progress) -> None:
        with open(self.run_dir / "episodes.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["episode", "frames", "reward_per_step", "length", "collision"])
            w.writerows(prog.episode_log)
        (self.run_dir / "validation.json").write_text(json.dumps(prog.val_log, indent=2))
        plot_training_curve(prog.episode_log, self.run_dir / "training_curve.png")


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
    ax.plot(ep[k - 1 :], roll, color="C0", label=f"rolling mean ({k})")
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
@dataclass
class Member:
    """One member of a population: one training run (its seed, its reward, its run dir, its config as
    plain data for its checkpoints, its logger)."""

    seed: int
    reward: object
    run_dir: Path
    config: dict
    logger: object = None


@dataclass
class Pending:
    """A member's validation, asked for at a batch boundary and run with the other members' (the state
    it validates is cut then: what a lone run would validate and save at that batch)."""

    member: int
    snapshot: tuple  # Validator.agent_snapshot
    state: dict  # the member's checkpoint at that batch (best.pt, if it is the best)
    progress: Progress  # its progress at that batch
    final: bool  # its episode budget was reached: it trains no more


class Trainer:
    """The training loop of a population of members (``members``; default: one, the run of ``cfg``): every
    member has its own networks, seed, reward, replay data, clipping, optimiser state, target networks,
    SWA average, validation, best.pt, early stop and checkpoints (``population.py``); the env steps every
    member's events in one batch, one update steps every member, and the members due for validation are
    validated in one batch. ``run_dir``: the population's own dir (its last.pt and replay buffer, which
    a resume reads); a population of one keeps everything in it."""

    def __init__(
        self,
        cfg,
        splits: Splits,
        run_dir: Path,
        logger=None,
        config: dict | None = None,
        members: list | None = None,
        drivers=None,
    ):
        """``cfg``: the typed training config (``apps/config.py: TrainConfig``) the members share (apart from
        their seeds and reward weights); ``config``: the same as plain data, saved in every checkpoint
        (default: ``cfg`` as a dict); ``drivers``: the IDMParams of the human drivers behind the car when
        ``cfg.platoon.pattern`` has them (the app resolves ``platoon.driver``)."""
        self.cfg, self.splits, self.run_dir = cfg, splits, Path(run_dir)
        self.members = members or [
            Member(cfg.seed, cfg.reward, self.run_dir, config if config is not None else asdict(cfg), logger)
        ]
        n = self.n_members = len(self.members)
        a = cfg.agent
        if n > 1 and a.validate_both:
            raise ValueError("agent.validate_both is a diagnostic of a run alone, not of a population member")
        seed_everything(self.members[0].seed)
        self.clock = Clock()
        t0 = time.perf_counter()
        self.safety = filter_params(cfg.safety)
        train, weights, self.mixture = splits.train, None, None
        if cfg.data.mixture:
            self.mixture = build_mixture(cfg.data.mixture, splits.train, float(cfg.env.dt), float(cfg.env.a_emergency))
            train, weights = self.mixture.events, self.mixture.weights
            print(f"[eco_torchrl] training mixture: {self.mixture.describe()}")
        # the normalisation: the data's training events' (default), or every event of the mixture
        norm_events = train if a.obs_norm_on == "mixture" else splits.train
        self.loc, self.scale = obs_stats(norm_events, cfg.env)
        self.critic_spec = ObsSpec.critic_only(cfg.env, a.critic_obs)  # the critic's own features (or None)
        # the critic's features are normalised as the actor's observation is: only with agent.obs_norm
        with_norm = self.critic_spec is not None and a.obs_norm
        critic_norm = obs_stats(norm_events, cfg.env, self.critic_spec) if with_norm else None
        rewards = [m.reward for m in self.members]
        self.device = resolve_device(cfg.device)  # env, buffer, networks, losses (validation: on the cpu)
        k = humans_behind(cfg.platoon.pattern)
        if k and drivers is None:
            raise ValueError(f"platoon.pattern={cfg.platoon.pattern!r}: the drivers' IDMParams are needed (drivers=)")
        self.env = make_train_env(
            train,
            cfg,
            self.loc.to(self.device),
            self.scale.to(self.device),
            seed=self.members[0].seed,
            device=self.device,
            safety_filter=self.safety is not None,
            weights=weights,
            rewards=rewards,
            behind=(k, drivers, cfg.platoon.b_max) if k else None,
            critic_norm=None if critic_norm is None else tuple(x.to(self.device) for x in critic_norm),
        )
        self.critic_norm = critic_norm
        self.replay_keys = replay_keys(self.critic_spec is not None)
        self.base_env = self.env.base_env
        self.base_env.set_replica_seeds([m.seed for m in self.members])
        self.action_spec = action_spec_of(cfg.env)
        # the expected episode length under the training distribution (uniform, or the mixture's weights)
        mean_steps = (
            float(train.length.float().mean()) - 1
            if weights is None
            else float((weights * (train.length.double() - 1)).sum())
        )
        self.frame_budget = int(cfg.episodes * mean_steps)
        self.agent = make_agent(
            cfg,
            self.env,
            self.action_spec,
            self.frame_budget,
            [m.seed for m in self.members],
            device=self.device,
        )
        self.collect_policy, self._warmup = make_collect_policy(self.agent, self.action_spec, self.safety, cfg.env)
        self.buffer = make_buffer(a, self.agent.streams, device=self.device)
        # the oracle's plans on the training events (agent.demo_oracle, and agent.demo_extra's: from a policy's states
        # on them, or on training-seed stress scenarios): BC pretraining, the BC term and the replay's demonstrations
        self.demos = None
        sources = [a.demo_oracle, *a.demo_extra]
        if a.demo_oracle:
            norm = (self.loc, self.scale) if a.obs_norm else (None, None)
            gap_max = float(a.obs_gap_max)
            self.demos = oracle_demonstrations(sources, splits.train, cfg.env, lambda x: observe(x, gap_max), *norm).to(
                self.device
            )
            print(
                f"[eco_torchrl] demonstrations: {len(self.demos):,} oracle steps of {self.demos.events} events "
                f"({len(sources)} oracle run dirs; {self.demos.left_out} plans left out: not converged)"
            )
        self.demo_transitions = None
        if a.demo_oracle and a.demo_fraction > 0:  # the same plan as whole transitions, for the replay batches
            # the critic's features as the env gives them
            critic = None if self.critic_spec is None else (self.critic_spec, *(critic_norm or (None, None)))
            self.demo_transitions = oracle_transitions(
                sources, splits.train, cfg.env, rewards, lambda x: observe(x, gap_max), *norm, critic
            ).to(self.device)
        self.progress = [Progress(next_eval=cfg.eval_interval) for _ in range(n)]
        self.done = [False] * n  # trains no more (budget reached or stopped early, validated)
        self.pending: list[Pending] = []
        self.validator = Validator(
            splits.val, cfg, self.safety, self.agent, self.loc, self.scale, a.gamma, rewards, self.critic_norm
        )
        extra = {"obs_loc": self.loc, "obs_scale": self.scale, "data": splits.data, "split": splits.split}
        self.checkpointer = Checkpointer(
            self.run_dir, self.agent, self.buffer, self.base_env, extra={**extra, "config": self.members[0].config}
        )
        self.writers = [RunWriter(m.run_dir) for m in self.members]
        self.stop_requested = False  # set by a signal handler (apps/train.py): stop at the end of the batch
        self._collector, self._resumed = None, None
        self.timing["startup"] += time.perf_counter() - t0

    @property
    def frames(self) -> int:
        """The population's frames so far (a member that finished stopped counting)."""
        return max(prog.frames for prog in self.progress)

    @property
    def fraction(self) -> float:
        """The training fraction, frames / frame budget: the one value every schedule reads (the learning
        rate, the BC term, the demonstrations' share; SWA's start compares frames with its share of the budget)."""
        return self.frames / max(1, self.frame_budget)

    @property
    def timing(self) -> dict[str, float]:
        """Wall seconds per part of the run so far (``timing.json``): the clock's."""
        return self.clock.parts

    # the loop ------------------------------------------------------------------
    def train(self, progress_bar: bool = True) -> list[Progress]:
        """Collect a batch, put it in the replay buffer, update, log, validate, until every member's
        budget (or early stop, or a stop signal at a batch boundary); returns each member's progress."""
        if all(self.done) or all(prog.episodes >= self.cfg.episodes or prog.stopped_early for prog in self.progress):
            return self.progress
        frames = self.frames
        if frames == 0 and self.demos is not None and self.cfg.agent.bc_pretrain_steps:
            with self.clock("update"):
                self.pretrain()
        self._warmup.active = frames < self.warmup_end
        collector = self._collector = self._start_collector()
        bar = _Bar(self, progress_bar)
        try:
            for batch in self.clock.timed(collector, "collect"):  # collect
                with self.clock("extend_log"):  # extend
                    frames += batch.numel() // self.n_members
                    self._count_frames(frames)
                    self._record_episodes(batch, bar)
                    self.buffer.extend(self.replay_batch(batch))
                    self._warmup.active = frames < self.warmup_end
                with self.clock("update"):  # update
                    losses = self.update_batch(frames)
                with self.clock("extend_log"):  # log
                    anneal_exploration_(self.agent.explore, batch.numel() // self.n_members)
                    self._log_batch(batch, losses, frames, bar)
                self._ask_validation()  # validate
                if all(self.done) or self._stop_if_requested():
                    break
        finally:
            collector.shutdown()
            bar.close()
        return self.progress

    @property
    def warmup_end(self) -> int:
        """The frames of random warm-up actions: ``agent.warmup_frames`` rounded up to whole batches (the
        actor takes over at a batch boundary)."""
        a = self.cfg.agent
        return math.ceil(a.warmup_frames / a.frames_per_batch) * a.frames_per_batch

    def _start_collector(self):
        collector = make_collector(self.env, self.collect_policy, self.cfg.agent)
        if self._resumed is not None:  # continue the episodes in flight exactly where the checkpoint left them
            self._restore_rollout(collector, self._resumed)
            self._resumed = None
        return collector

    def _count_frames(self, frames: int) -> None:
        for p, prog in enumerate(self.progress):
            if not self.done[p] and not self._frozen(p):
                prog.frames = frames

    def update_batch(self, frames: int) -> dict:
        """The batch's ``updates_per_batch`` updates once the warm-up frames are in (none before): their
        samples drawn at once (the same uniform draws, one gather), the learning rate set once, and the
        losses' finiteness read once, after the last. Returns the last update's losses."""
        a, losses = self.cfg.agent, {}
        if frames < a.warmup_frames:
            return losses
        samples = self.buffer.sample(a.batch_size * a.updates_per_batch)
        samples = samples.reshape(self.n_members, a.updates_per_batch, a.batch_size)
        f = self._demo_fraction()
        if f > 0:  # that share of every member's batches drawn from the oracle's transitions
            samples = mix_demonstrations(samples, self.demo_transitions, self.agent.streams.gens, f)
        self.agent.update.set_lr_factor(self._lr_factor())
        flags = []
        for i in range(a.updates_per_batch):
            t = time.perf_counter()
            losses, finite = self.update(samples[:, i])
            flags.append(finite)
            self.clock.once("first_update", time.perf_counter() - t)  # torch.compile's (part of "update")
        if not bool(torch.stack(flags).all()):  # the batch's one host sync
            bad = next(i for i, ok in enumerate(flags) if not ok)
            raise TrainingError(
                f"non-finite loss at update {self.progress[0].updates - len(flags) + bad} "
                f"({', '.join(f'{k} {v.tolist()}' for k, v in losses.items())} at the batch's last update); "
                f"last good checkpoint kept in {self.run_dir}"
            )
        return losses

    def _log_batch(self, batch, losses: dict, frames: int, bar: "_Bar") -> None:
        """The batch's training scalars to each member's logger, and the progress bar's figures."""
        fps = bar.fps(frames)
        if any(m.logger is not None for m in self.members):
            shared = {
                "train/fps": fps,
                "train/noise_std": exploration_std(self.agent.explore, batch),
                "train/lr_factor": self._lr_factor(),
            }
            for p, m in enumerate(self.members):
                if m.logger is not None and not self.done[p]:
                    self._log(
                        p,
                        {
                            **{f"train/{k}": v[p] for k, v in losses.items()},
                            **shared,
                            "train/cumulative_collisions": self.progress[p].collisions,
                            "train/episodes": self.progress[p].episodes,
                        },
                        frames,
                    )
        bar.show(frames, fps)

    def _stop_if_requested(self) -> bool:
        """After a stop signal (apps/train.py): everything saved at this batch boundary, and True."""
        if not self.stop_requested:
            return False
        if self.pending:
            self.flush_validation()  # (which saves last.pt)
        else:
            self.save_last()
        return True

    def update(self, sample=None) -> tuple[dict, torch.Tensor]:
        """One step of every loss of every member on one batch [members, batch] (default: sampled now),
        the actor and the target networks every ``actor_delay`` steps (``agent.update``: compiled whole),
        then the SWA average. Returns (each loss per member [members], the losses' finite flag)."""
        ag, a = self.agent, self.cfg.agent
        updates = max(prog.updates for prog in self.progress)  # (a finished member stopped counting)
        if sample is None:
            sample = self.buffer.sample(a.batch_size)
        step_actor = updates % ag.actor_delay == 0
        w_bc = self._bc_weight() if step_actor else 0.0
        terms = ()
        if w_bc > 0:  # the TD3+BC-style term: each member's own demonstrations
            terms = (("loss_bc", bc_term, (*self.demos.sample(ag.streams.gens, a.batch_size), torch.tensor(w_bc))),)
        losses, finite = ag.update(member_batch(sample), step_actor, terms)
        # (SWA's start as frames against swa_start x budget: the recorded runs' comparison, exact at its boundary)
        if step_actor and ag.swa is not None and self.frames >= a.swa_start * self.frame_budget:
            if updates % a.swa_every == 0:
                ag.swa.update_parameters(ag.actor)
        for p, prog in enumerate(self.progress):
            if not self.done[p] and not self._frozen(p):
                prog.updates += 1
        return losses, finite

    def _demo_fraction(self) -> float:
        a = self.cfg.agent
        if self.demo_transitions is None:
            return 0.0
        return demo_fraction(self.fraction, a.demo_fraction, a.demo_anneal_frac)

    def _bc_weight(self) -> float:
        a = self.cfg.agent
        if self.demos is None or not a.bc_weight:
            return 0.0
        return float(a.bc_weight) * bc_factor(self.fraction, a.bc_anneal_frac)

    def pretrain(self) -> None:
        """``agent.bc_pretrain_steps`` behaviour-cloning steps of every member's actor on the oracle's
        demonstrations, then the target actor set to it (the critic learns from the first update on)."""
        a, ag = self.cfg.agent, self.agent
        last = pretrain_actor(ag.actor, self.demos, ag.streams.gens, a.bc_pretrain_steps, a.batch_size, a.bc_lr)
        if ag.has_target_actor():
            with torch.no_grad():
                ag.loss.target_actor_network_params.update_(ag.loss.actor_network_params.detach().clone())
        print(f"[eco_torchrl] BC pretraining: {a.bc_pretrain_steps} steps, last loss per member {last}")

    def _lr_factor(self) -> float:
        a = self.cfg.agent
        return lr_factor(a.lr_schedule, self.fraction, a.lr_end)

    # validation, checkpoints ------------------------------------------------------
    def _frozen(self, p: int) -> bool:
        """Member p has reached its budget and waits for its last validation: its counts stand still."""
        return any(x.member == p and x.final for x in self.pending)

    def _ask_validation(self) -> None:
        """Cut a snapshot of each member due for validation (its episodes reached the next validation, or
        its budget); validate them together once every member still training has one (a population of
        one: at once)."""
        cfg = self.cfg
        for p, prog in enumerate(self.progress):
            if self.done[p] or any(x.member == p for x in self.pending):  # (a frozen member is pending)
                continue
            if prog.episodes >= prog.next_eval or prog.episodes >= cfg.episodes:
                with self.clock("checkpoint"):
                    self.pending.append(
                        Pending(
                            p,
                            self.validator.agent_snapshot(p),
                            self.member_state(p, prog.state()),
                            Progress(**copy.deepcopy(prog.state())),
                            prog.episodes >= cfg.episodes,
                        )
                    )
        waiting = {x.member for x in self.pending}
        if self.pending and all(self.done[p] or p in waiting for p in range(self.n_members)):
            self.flush_validation()

    def flush_validation(self) -> None:
        """Validate every pending snapshot in one batch; per member, as a lone run does at its validation:
        the validation row, the best score and best.pt, early stop, last.pt, the curves."""
        if not self.pending:
            return
        pend, self.pending = self.pending, []
        with self.clock("validate"):
            rows = self.validator([x.snapshot for x in pend])
        with self.clock("checkpoint"):
            self._record_validations(pend, rows)
            self.save_last()

    def _record_validations(self, pend: list[Pending], rows: list[dict]) -> None:
        """Per validated member: its validation row, best score and best.pt, early stop, its last.pt
        (a population's member), its curves."""
        for x, m in zip(pend, rows):
            p, cfg = x.member, self.cfg
            for k in ("fuel_per_km_ml", "fuel_mean", "collisions"):
                if not math.isfinite(float(m[k])):
                    raise TrainingError(
                        f"non-finite validation metric {k}; last good checkpoint kept in {self.members[p].run_dir}"
                    )
            live, at_val = self.progress[p], x.progress  # at_val: the member at its validation's batch
            at_val.val_log.append(
                {
                    "episode": at_val.episodes,
                    "frames": at_val.frames,
                    **{k: m[k] for k in VAL_KEYS},
                    **{k: m[k] for k in STRESS_VAL_KEYS if k in m},
                    **{k: v for k, v in m.items() if k.startswith(("target_", "online_"))},
                }
            )
            self._log(
                p,
                {
                    f"val/{k}": v
                    for k, v in at_val.val_log[-1].items()
                    if k not in ("episode", "frames") and not isinstance(v, dict)
                },
                at_val.frames,
            )
            improved = m["score"] > at_val.best_score
            if improved:
                at_val.best_score, at_val.best_episode, at_val.stale_evals = m["score"], at_val.episodes, 0
            else:
                at_val.stale_evals += 1
            if cfg.early_stop and at_val.stale_evals >= cfg.early_stop:
                at_val.stopped_early = True
                print(
                    f"[eco_torchrl] {self._name(p)}early stop at episode {at_val.episodes}: no better validation score "
                    f"in {cfg.early_stop} validations (best {at_val.best_score:.4f} at episode {at_val.best_episode})"
                )
            while at_val.next_eval <= at_val.episodes:
                at_val.next_eval += cfg.eval_interval
            if x.final or at_val.stopped_early:  # the member ends where its validation was asked
                self.progress[p], self.done[p] = at_val, True
            else:  # the member trained on since: its counts and episode log go on, the validation's results join
                for k in ("val_log", "best_score", "best_episode", "stale_evals", "next_eval"):
                    setattr(live, k, getattr(at_val, k))
            state = {**x.state, "progress": at_val.state()}
            if improved:
                atomic_save(state, self.members[p].run_dir / "best.pt")
            if not self._in_group_dir(p):  # in its own dir: its own last.pt (evaluate.py reads it)
                atomic_save({**state, "rollout": {}}, self.members[p].run_dir / "last.pt")
            self.writers[p].write(self.progress[p])

    def member_state(self, p: int, progress: dict) -> dict:
        """Member p's checkpoint as a lone run writes it (its slices of the stacked state; no rollout)."""
        st = self.checkpointer.state(progress)
        ag = self.agent
        st["loss"] = member_state(st["loss"], p, self.n_members)
        st["actor"] = member_state(st["actor"], p, self.n_members)
        st["swa"] = member_state(st["swa"], p, self.n_members) if st["swa"] else {}
        st["optimizer"] = member_optimizer_state(st["optimizer"], ag.member_axes, p, self.n_members)
        env = self.base_env
        st["rng"] = {
            **st["rng"],
            "torch": ag.streams.gens[p].get_state(),
            "env": env.rng_state(p),
            "preview_noise": env.preview_noise_state(p),
        }
        st["rng"].pop("streams", None)
        st["config"] = self.members[p].config
        return st

    def save_last(self) -> Path:
        """``last.pt`` of the population in its run dir, with the replay buffer and the rollout in flight
        (the env's episodes and the collector's carried step), so that a resumed run continues exactly (at
        a batch boundary, where it is saved), with every member's progress."""
        extra = {
            "members": [
                {"progress": prog.state(), "done": d, "run_dir": str(m.run_dir), "config": m.config}
                for prog, d, m in zip(self.progress, self.done, self.members)
            ]
        }
        return self.checkpointer.save(
            "last", self.progress[0].state(), with_buffer=True, rollout=self.rollout_state(), extra=extra
        )

    def load(self, path: Path, with_buffer: bool = True) -> None:
        s = self.checkpointer.load(path, with_buffer=with_buffer)
        if self.agent.target_updater is not None:
            self.agent.target_updater.refresh()
        self.agent.update.refresh()
        if "members" in s:
            if len(s["members"]) != self.n_members:
                raise TrainingError(f"{path}: a population of {len(s['members'])} members, not {self.n_members}")
            self.progress = [Progress(**m["progress"]) for m in s["members"]]
            # a member that ended at its budget trains on when resumed with a larger one
            self.done = [
                bool(m["done"]) and (prog.stopped_early or prog.episodes >= self.cfg.episodes)
                for m, prog in zip(s["members"], self.progress)
            ]
        else:
            self.progress = [Progress(**s["progress"])]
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
        # each member's stream; a run alone's checkpoint without them (a member's own, or an older one)
        # holds its stream's state as "torch"
        self.agent.streams.set_states(s["rng"].get("streams", [s["rng"]["torch"]]))

    def write_curves(self) -> None:
        for w, prog in zip(self.writers, self.progress):
            w.write(prog)

    # bookkeeping -------------------------------------------------------------------
    def _record_episodes(self, batch, bar) -> None:
        done_all = batch["next", "done"].squeeze(-1).reshape(self.n_members, -1)
        if not done_all.any():
            return
        ret_all = batch["next", "episode_reward"].squeeze(-1).reshape(self.n_members, -1)
        steps_all = batch["next", "step_count"].squeeze(-1).reshape(self.n_members, -1)
        coll_all = batch["next", "collision"].squeeze(-1).reshape(self.n_members, -1)
        for p, prog in enumerate(self.progress):
            done = done_all[p]
            if self.done[p] or self._frozen(p) or not done.any():
                continue
            ret, steps, coll = ret_all[p][done], steps_all[p][done], coll_all[p][done]
            rps = []
            for r, s_, c in zip(ret.tolist(), steps.tolist(), coll.tolist()):
                prog.episodes += 1
                prog.collisions += int(c)
                prog.episode_log.append((prog.episodes, prog.frames, r / max(1, s_), int(s_), int(c)))
                rps.append(r / max(1, s_))
            # one logger call per batch: the mean over the episodes that ended in it (episodes.csv has each)
            self._log(
                p,
                {"episode/reward_per_step": sum(rps) / len(rps), "episode/length": float(steps.float().mean())},
                prog.episodes,
            )
        bar.update(min(prog.episodes for prog in self.progress))

    def replay_batch(self, batch):
        """What the replay buffer stores, [members, n] (member p's transitions in row p). Behind the safety filter:
        the applied action (or the actor's own, ``safety.buffer_action=policy``), and the intervention
        penalty ``safety.penalty``."""
        flat = batch.reshape(self.n_members, -1)
        if self.safety is None or "action_policy" not in flat.keys():
            return flat.select(*self.replay_keys)
        out = flat.select(*self.replay_keys).clone(False)
        if self.safety.penalty > 0:
            out.set(
                ("next", "reward"),
                out.get(("next", "reward"))
                - self.safety.penalty * (flat.get("action_policy") - flat.get("action")).abs(),
            )
        if self.safety.buffer_action == "policy":
            out.set("action", flat.get("action_policy"))
        elif self.safety.buffer_action != "applied":
            raise ValueError(f"safety.buffer_action must be 'applied' or 'policy', got {self.safety.buffer_action!r}")
        return out

    def _name(self, p: int) -> str:
        return "" if self._in_group_dir(p) else f"member {p} ({self.members[p].run_dir}): "

    def _in_group_dir(self, p: int) -> bool:
        """Member p writes into the run's own dir (a run alone), not a dir of its own."""
        return Path(self.members[p].run_dir).resolve() == self.run_dir.resolve()

    def _log(self, p: int, values: dict, step: int) -> None:
        logger = self.members[p].logger
        if logger is not None:
            finite = {k: float(v) for k, v in values.items() if v is not None and math.isfinite(float(v))}
            if finite:
                logger.log_metrics(finite, step=step)  # one call (wandb: one payload)


class _Bar:
    """The episodes' progress bar of ``Trainer.train``: shown from the first update on, so that its
    rate (and ETA) leaves out the warm-up and torch.compile; and the frame rate of the run so far."""

    def __init__(self, trainer: Trainer, enabled: bool):
        self.trainer, self.enabled, self.bar = trainer, enabled, None
        self.t0, self.f0 = time.perf_counter(), trainer.frames
        if enabled:
            print(
                "[eco_torchrl] warm-up frames, then the first update (compiling it: rl/update.py); the progress bar "
                "starts after it",
                flush=True,
            )

    def fps(self, frames: int) -> float:
        return (frames - self.f0) / max(1e-9, time.perf_counter() - self.t0)

    def update(self, episodes: int) -> None:
        if self.bar is not None:
            self.bar.update(min(episodes, self.trainer.cfg.episodes) - self.bar.n)

    def show(self, frames: int, fps: float) -> None:
        tr = self.trainer
        if self.enabled and self.bar is None and "first_update" in tr.timing:
            self.bar = tqdm(
                total=tr.cfg.episodes,
                initial=min(p.episodes for p in tr.progress),
                desc="episodes",
                unit="ep",
                dynamic_ncols=True,
                mininterval=1.0 if sys.stderr.isatty() else 15.0,
            )
        if self.bar is not None:
            self.bar.set_postfix(
                frames=frames,
                upd=tr.progress[0].updates,
                fps=f"{fps:,.0f}",
                coll=sum(p.collisions for p in tr.progress),
                refresh=False,
            )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def member_optimizer_state(sd: dict, axes: list, p: int, members: int) -> dict:
    """Member p's slice of a stacked optimiser's ``state_dict`` (``axes``: each parameter's member axis; a
    population of one: all of it)."""
    if members == 1:
        axes = [None] * len(axes)
    state = {}
    for i, st in sd["state"].items():
        ax = axes[int(i)]
        state[i] = {
            k: (v.narrow(ax, p, 1).clone() if ax is not None and v.ndim else v.clone()) if torch.is_tensor(v) else v
            for k, v in st.items()
        }  # (a copy: the state of this batch)
    return {"state": state, "param_groups": sd["param_groups"]}
