"""A population's bookkeeping, member by member: each member's ``Progress`` (frames, updates, episodes,
collisions, its episode log, its validations, best score and early stop), its ``Member`` record (seed,
reward, run dir, config, logger), a validation it waits for (``Pending``), and the progress bar of the
training loop (``ProgressBar``)."""

from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from tqdm import tqdm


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

    def copy(self) -> "Progress":
        return Progress(**self.state())

    def record_episodes(self, returns: list, steps: list, collisions: list) -> list[float]:
        """The episodes that ended in a batch (their returns, lengths, collision flags) into the counts and
        the episode log; returns their rewards per step."""
        rps = []
        for r, s, c in zip(returns, steps, collisions):
            self.episodes += 1
            self.collisions += int(c)
            rps.append(r / max(1, s))
            self.episode_log.append((self.episodes, self.frames, rps[-1], int(s), int(c)))
        return rps

    def record_validation(self, row: dict, keys: list, eval_interval: int, early_stop: int) -> bool:
        """A validation's ``row`` (its ``keys``) into the log, the best score and the early stop's patience
        (``early_stop`` validations without a better score; 0: never); True when it is the best so far."""
        self.val_log.append({"episode": self.episodes, "frames": self.frames, **{k: row[k] for k in keys}})
        improved = row["score"] > self.best_score
        if improved:
            self.best_score, self.best_episode, self.stale_evals = row["score"], self.episodes, 0
        else:
            self.stale_evals += 1
        if early_stop and self.stale_evals >= early_stop:
            self.stopped_early = True
        while self.next_eval <= self.episodes:
            self.next_eval += eval_interval
        return improved

    def take_validation(self, other: "Progress") -> None:
        """The results of a validation made on ``other`` (this member at an earlier batch) joined to it."""
        for k in ("val_log", "best_score", "best_episode", "stale_evals", "next_eval"):
            setattr(self, k, getattr(other, k))


@dataclass
class Member:
    """One member of a population: one training run (its seed, its reward, its run dir, its config as
    plain data for its checkpoints, its logger)."""

    seed: int
    reward: object
    run_dir: Path
    config: dict
    logger: object = None

    def log(self, values: dict, step: int) -> None:
        """The finite ones of ``values`` to the member's logger, in one call (wandb: one payload)."""
        finite = {k: float(v) for k, v in values.items() if v is not None and math.isfinite(float(v))}
        if self.logger is not None and finite:
            self.logger.log_metrics(finite, step=step)


@dataclass
class Pending:
    """A member's validation, asked for at a batch boundary and run with the other members' (the state
    it validates is cut then: what a lone run would validate and save at that batch)."""

    member: int
    snapshot: tuple  # Validator.agent_snapshot
    state: dict  # the member's checkpoint at that batch (best.pt, if it is the best)
    progress: Progress  # its progress at that batch
    final: bool  # its episode budget was reached: it trains no more


class ProgressBar:
    """The episodes' progress bar of the training loop: shown from the first update on, so that its rate
    (and ETA) leaves out the warm-up and torch.compile; and the frame rate of the run so far."""

    def __init__(self, episodes: int, frames: int, enabled: bool):
        self.total, self.enabled, self.bar = episodes, enabled, None
        self.t0, self.f0 = time.perf_counter(), frames
        if enabled:
            print(
                "[eco_torchrl] warm-up frames, then the first update (compiling it: rl/update.py); the progress bar "
                "starts after it",
                flush=True,
            )

    def fps(self, frames: int) -> float:
        return (frames - self.f0) / max(1e-9, time.perf_counter() - self.t0)

    def show(self, progress: list, frames: int, fps: float, started: bool) -> None:
        episodes = min(min(p.episodes for p in progress), self.total)
        if self.enabled and self.bar is None and started:
            self.bar = tqdm(
                total=self.total,
                initial=episodes,
                desc="episodes",
                unit="ep",
                dynamic_ncols=True,
                mininterval=1.0 if sys.stderr.isatty() else 15.0,
            )
        if self.bar is not None:
            self.bar.update(episodes - self.bar.n)
            self.bar.set_postfix(
                frames=frames,
                upd=progress[0].updates,
                fps=f"{fps:,.0f}",
                coll=sum(p.collisions for p in progress),
                refresh=False,
            )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
