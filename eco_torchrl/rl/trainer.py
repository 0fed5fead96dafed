"""The training loop of a population of members (a run alone: a population of one): collect, extend,
update, log, validate. The run's parts come from ``builders.make_run``; the update is the agent's compiled
step (``update.Update``); the levers (``levers/``) join through their hooks; each member's bookkeeping is
``progress.Progress``; validation is the ``Validator``'s (validator.py), checkpoints the ``Checkpointer``'s
(checkpoint.py); the curves are written by what the app hands in (``curves``: ``report.training``)."""

from __future__ import annotations

import random
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from ..data import Splits
from .builders import anneal_exploration_, exploration_std, lr_factor, make_collector, make_run, replay_transitions
from .checkpoint import (
    Checkpointer,
    TrainingError,
    atomic_save,
    member_checkpoint,
    restore_rollout,
    rollout_state,
)
from .clock import Clock
from .levers import Run, make_levers
from .population import member_batch, member_batches
from .progress import Member, Pending, Progress, ProgressBar
from .validator import STRESS_VAL_KEYS, VAL_KEYS, Validator


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


class Trainer:
    """The training loop of a population of members (``members``; default: one, the run of ``cfg``): every
    member has its own networks, seed, reward, replay data, clipping, optimiser state, target networks,
    SWA average, validation, best.pt, early stop and checkpoints; the env steps every member's events in
    one batch, one update steps every member, and the members due for validation are validated in one
    batch. ``run_dir``: the population's own dir (its last.pt and replay buffer, which a resume reads); a
    population of one keeps everything in it."""

    def __init__(
        self,
        cfg,
        splits: Splits,
        run_dir: Path,
        logger=None,
        config: dict | None = None,
        members: list | None = None,
        drivers=None,
        curves=None,
    ):
        """``cfg``: the typed training config (``apps/config.py: TrainConfig``) the members share (apart from
        their seeds and reward weights); ``config``: the same as plain data, saved in every checkpoint
        (default: ``cfg`` as a dict); ``drivers``: the IDMParams of the human drivers behind the car when
        ``cfg.platoon.pattern`` has them (the app resolves ``platoon.driver``); ``curves(run_dir, progress, plot)``:
        writes a member's curves after each of its validations, ``plot`` once it is done
        (``report.training.write_curves``; None: none)."""
        self.cfg, self.splits, self.run_dir, self.curves = cfg, splits, Path(run_dir), curves
        self.members = members or [
            Member(cfg.seed, cfg.reward, self.run_dir, config if config is not None else asdict(cfg), logger)
        ]
        n = self.n_members = len(self.members)
        if n > 1 and cfg.agent.validate_both:
            raise ValueError("agent.validate_both is a diagnostic of a run alone, not of a population member")
        seed_everything(self.members[0].seed)
        self.clock = Clock()
        t0 = time.perf_counter()
        rewards = [m.reward for m in self.members]
        parts = self.parts = make_run(cfg, splits, [m.seed for m in self.members], rewards, drivers)
        self.env, self.base_env, self.agent, self.buffer = parts.env, parts.env.base_env, parts.agent, parts.buffer
        self.safety, self.mixture, self.frame_budget, self.device = (
            parts.safety,
            parts.mixture,
            parts.frame_budget,
            parts.device,
        )
        self.loc, self.scale, self.collect_policy = parts.loc, parts.scale, parts.collect_policy
        self.run = Run(cfg, splits, self.agent, self.loc, self.scale, rewards, parts.device)  # what levers read
        self.levers = make_levers(self.run)
        self.progress = [Progress(next_eval=cfg.eval_interval) for _ in range(n)]
        self.done = [False] * n  # trains no more (budget reached or stopped early, validated)
        self.pending: list[Pending] = []
        self.validator = Validator(
            splits.val, cfg, self.safety, self.agent, self.loc, self.scale, cfg.agent.gamma, rewards
        )
        extra = {"obs_loc": self.loc, "obs_scale": self.scale, "data": splits.data, "split": splits.split}
        self.checkpointer = Checkpointer(
            self.run_dir, self.agent, self.buffer, self.base_env, extra={**extra, "config": self.members[0].config}
        )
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
        rate, the levers'; SWA's start compares frames with its share of the budget)."""
        return self.frames / max(1, self.frame_budget)

    @property
    def timing(self) -> dict[str, float]:
        """Wall seconds per part of the run so far (``timing.json``): the clock's."""
        return self.clock.parts

    @property
    def warmup_end(self) -> int:
        """The frames of random warm-up actions: ``agent.warmup_frames`` rounded up to whole batches."""
        a = self.cfg.agent
        return -(-a.warmup_frames // a.frames_per_batch) * a.frames_per_batch

    def training(self) -> list[int]:
        """The members that still count frames, updates and episodes."""
        frozen = {x.member for x in self.pending if x.final}  # at its budget, waiting for its last validation
        return [p for p in range(self.n_members) if not self.done[p] and p not in frozen]

    # the loop ------------------------------------------------------------------
    def train(self, progress_bar: bool = True) -> list[Progress]:
        """Collect a batch, put it in the replay buffer, update, log, validate, until every member's
        budget (or early stop, or a stop signal at a batch boundary); returns each member's progress."""
        cfg, ag, P = self.cfg, self.agent, self.n_members
        if all(self.done) or all(p.episodes >= cfg.episodes or p.stopped_early for p in self.progress):
            return self.progress
        frames = self.frames
        if frames == 0:
            with self.clock("update"):
                for lever in self.levers:
                    lever.before_training(self.run)
        self.parts.warmup.active = frames < self.warmup_end
        collector = self._collector = make_collector(self.env, self.collect_policy, cfg.agent)
        if self._resumed is not None:  # continue the episodes in flight exactly where the checkpoint left them
            restore_rollout(collector, self.base_env, ag.streams, self._resumed)
            self._resumed = None
        bar = ProgressBar(cfg.episodes, frames, progress_bar)
        try:
            for batch in self.clock.timed(collector, "collect"):  # collect
                with self.clock("extend_log"):  # extend
                    frames += batch.numel() // P
                    for p in self.training():
                        self.progress[p].frames = frames
                    self._record_episodes(batch)
                    self.buffer.extend(self.replay_batch(batch))
                    self.parts.warmup.active = frames < self.warmup_end
                with self.clock("update"):  # update
                    losses = self.update_batch(frames)
                with self.clock("extend_log"):  # log
                    anneal_exploration_(ag.explore, batch.numel() // P)
                    fps = bar.fps(frames)
                    shared = {"train/fps": fps, "train/lr_factor": self._lr_factor()}
                    if any(m.logger is not None for m in self.members):
                        shared["train/noise_std"] = exploration_std(ag.explore, batch)
                    for p in self.training():
                        prog = self.progress[p]
                        counts = {"train/cumulative_collisions": prog.collisions, "train/episodes": prog.episodes}
                        self.members[p].log(
                            {**{f"train/{k}": v[p] for k, v in losses.items()}, **shared, **counts}, frames
                        )
                    bar.show(self.progress, frames, fps, "first_update" in self.timing)
                self._ask_validation()  # validate
                if all(self.done) or self._stop_if_requested():
                    break
        finally:
            collector.shutdown()
            bar.close()
        return self.progress

    def replay_batch(self, batch):
        """What the replay buffer stores of a collected batch, [members, n] (``builders.replay_transitions``)."""
        a = self.cfg.agent
        return replay_transitions(batch, self.n_members, self.safety, a.n_step, a.gamma)

    def update_batch(self, frames: int) -> dict:
        """The batch's ``updates_per_batch`` updates once the warm-up frames are in (none before): their
        samples drawn at once (the same uniform draws, one gather), then the levers' ``on_samples``, the
        learning rate set once, and the losses' finiteness read once, after the last. Returns the last
        update's losses."""
        a, losses = self.cfg.agent, {}
        if frames < a.warmup_frames:
            return losses
        beta = a.per_beta + (1.0 - a.per_beta) * min(1.0, self.fraction)  # (prioritized replay's: annealed to 1)
        samples = self.buffer.sample(a.batch_size * a.updates_per_batch, beta)
        samples = samples.reshape(self.n_members, a.updates_per_batch, a.batch_size)
        for lever in self.levers:
            samples = lever.on_samples(samples, self.fraction)
        self.agent.update.set_lr_factor(self._lr_factor())
        flags = []
        for batch in member_batches(samples):
            t = time.perf_counter()
            losses, finite = self.update(batch)
            if "priority" in losses:  # prioritized replay: the batch's transitions get their new priorities
                self.buffer.set_priority(
                    batch["index"].view(self.n_members, -1), losses.pop("priority").view(self.n_members, -1)
                )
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

    def update(self, sample=None) -> tuple[dict, torch.Tensor]:
        """One step of every loss of every member on one batch [members, batch] (default: sampled now; one
        batch dim: already member-major, ``population.member_batch``), with the levers' extra terms, the
        actor and the target networks every ``actor_delay`` steps
        (``agent.update``: compiled whole), then the SWA average. Returns (each loss per member [members],
        the losses' finite flag)."""
        ag, a = self.agent, self.cfg.agent
        updates = max(prog.updates for prog in self.progress)  # (a finished member stopped counting)
        sample = self.buffer.sample(a.batch_size) if sample is None else sample
        batch = sample if sample.batch_dims == 1 else member_batch(sample)
        step_actor = updates % ag.actor_delay == 0
        terms = tuple(t for lever in self.levers for t in lever.loss_terms(self.fraction, step_actor))
        losses, finite = ag.update(batch, step_actor, terms)
        # (SWA's start as frames against swa_start x budget: the recorded runs' comparison, exact at its boundary)
        if step_actor and ag.swa is not None and self.frames >= a.swa_start * self.frame_budget:
            if updates % a.swa_every == 0:
                ag.swa.update_parameters(ag.actor)
        for p in self.training():
            self.progress[p].updates += 1
        return losses, finite

    def _lr_factor(self) -> float:
        a = self.cfg.agent
        return lr_factor(a.lr_schedule, self.fraction, a.lr_end)

    def _record_episodes(self, batch) -> None:
        """The episodes that ended in ``batch``, member by member: counts, episode log, one logger call."""
        done_all = batch["next", "done"].squeeze(-1).reshape(self.n_members, -1)
        if not done_all.any():
            return
        per_member = lambda key: batch["next", key].squeeze(-1).reshape(self.n_members, -1)  # noqa: E731
        ret_all, steps_all, coll_all = per_member("episode_reward"), per_member("step_count"), per_member("collision")
        for p in self.training():
            done, prog = done_all[p], self.progress[p]
            if not done.any():
                continue
            steps = steps_all[p][done]
            rps = prog.record_episodes(ret_all[p][done].tolist(), steps.tolist(), coll_all[p][done].tolist())
            # one logger call per batch: the mean over the episodes that ended in it (episodes.csv has each)
            values = {"episode/reward_per_step": sum(rps) / len(rps), "episode/length": float(steps.float().mean())}
            self.members[p].log(values, prog.episodes)

    def _stop_if_requested(self) -> bool:
        """After a stop signal (apps/train.py): everything saved at this batch boundary, and True."""
        if not self.stop_requested:
            return False
        if self.pending:
            self.flush_validation()  # (which saves last.pt)
        else:
            self.save_last()
        return True

    # validation, checkpoints ------------------------------------------------------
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
                    state = member_checkpoint(
                        self.checkpointer.state(prog.state()), self.agent, self.base_env, p, self.members[p].config
                    )
                    snapshot = self.validator.agent_snapshot(p)
                    self.pending.append(Pending(p, snapshot, state, prog.copy(), prog.episodes >= cfg.episodes))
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
            for x, row in zip(pend, rows):
                self._record_validation(x, row)
            self.save_last()

    def _record_validation(self, x: Pending, row: dict) -> None:
        """Member x.member's validation: its row, best score and best.pt, early stop, its own last.pt (a
        population's member), its curves."""
        p, cfg, member = x.member, self.cfg, self.members[x.member]
        for k in ("fuel_per_km_ml", "fuel_mean", "collisions"):
            if not np.isfinite(float(row[k])):
                raise TrainingError(f"non-finite validation metric {k}; last good checkpoint kept in {member.run_dir}")
        keys = [*VAL_KEYS, *(k for k in STRESS_VAL_KEYS if k in row)]
        keys += [k for k in row if k.startswith(("target_", "online_"))]
        at_val = x.progress  # the member at its validation's batch
        improved = at_val.record_validation(row, keys, cfg.eval_interval, cfg.early_stop)
        logged = {f"val/{k}": v for k, v in at_val.val_log[-1].items() if k not in ("episode", "frames")}
        member.log({k: v for k, v in logged.items() if not isinstance(v, dict)}, at_val.frames)
        if at_val.stopped_early:
            print(
                f"[eco_torchrl] {self._name(p)}early stop at episode {at_val.episodes}: no better validation score "
                f"in {cfg.early_stop} validations (best {at_val.best_score:.4f} at episode {at_val.best_episode})"
            )
        if x.final or at_val.stopped_early:  # the member ends where its validation was asked
            self.progress[p], self.done[p] = at_val, True
        else:  # the member trained on since: its counts and episode log go on, the validation's results join
            self.progress[p].take_validation(at_val)
        state = {**x.state, "progress": at_val.state()}
        if improved:
            atomic_save(state, member.run_dir / "best.pt")
        if not self._in_group_dir(p):  # in its own dir: its own last.pt (evaluate.py reads it)
            atomic_save({**state, "rollout": {}}, member.run_dir / "last.pt")
        if self.curves is not None:  # (the figure once the member is done)
            self.curves(member.run_dir, self.progress[p], self.done[p])

    def save_last(self) -> Path:
        """``last.pt`` of the population in its run dir, with the replay buffer and the rollout in flight
        (the env's episodes and the collector's carried step), so that a resumed run continues exactly (at
        a batch boundary, where it is saved), with every member's progress."""
        members = [
            {"progress": prog.state(), "done": d, "run_dir": str(m.run_dir), "config": m.config}
            for prog, d, m in zip(self.progress, self.done, self.members)
        ]
        rollout = rollout_state(self._collector, self.base_env)
        return self.checkpointer.save(
            "last", self.progress[0].state(), with_buffer=True, rollout=rollout, extra={"members": members}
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

    def write_curves(self) -> None:
        if self.curves is not None:
            for m, prog in zip(self.members, self.progress):
                self.curves(m.run_dir, prog, True)

    def _name(self, p: int) -> str:
        return "" if self._in_group_dir(p) else f"member {p} ({self.members[p].run_dir}): "

    def _in_group_dir(self, p: int) -> bool:
        """Member p writes into the run's own dir (a run alone), not a dir of its own."""
        return Path(self.members[p].run_dir).resolve() == self.run_dir.resolve()
