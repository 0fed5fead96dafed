"""``python train.py``: one training run into its run dir (config.yaml, checkpoints, episodes.csv,
validation.json, training_curve.png, metrics.json with the test rows, timing.json).

Preemption: SIGINT, SIGTERM (what SLURM, Ray and submitit send before a kill) and, under submitit,
SIGUSR2 stop the run at the end of the current batch; ``last.pt`` then holds the whole state (networks,
optimiser, buffer, RNGs, the env's episodes in flight), so that ``resume=<run dir>`` continues exactly
as if nothing had happened. A run started again in the same run dir (a requeued submitit job) resumes
by itself."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from torchrl.record.loggers import get_logger

from ..data import build_splits
from ..evaluation.results import markdown_table, write_outputs
from ..physics.platoon import humans_behind
from ..physics.reward import WEIGHTS
from ..report.training import write_curves
from ..rl.algorithms import algorithm_class
from ..rl.checkpoint import load_checkpoint
from ..rl.trainer import Member, Trainer
from ..rl.validator import SCORE_RULE
from ..stress import generalization as gen
from .calibrate import platoon_driver
from .common import checked, cli_overrides, fail, override_key, reported, run_dir, sweep_identity, typed
from .config import TrainConfig
from .evaluate import baseline_trajectories, check_fuel_config, compare_models, member_generalization

FINAL_BASELINES = ["human", "idm"]  # the rows beside the policy in a run's test table
POPULATION_KEYS = ("seed", "name")  # besides the reward weights: what a population's members may vary
STOP_SIGNALS = tuple(s for s in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGUSR2", None)) if s is not None)


def drivers_of(tc):
    """The IDMParams of the human drivers behind the car in training (``platoon.driver``), or None when
    ``platoon.pattern`` has none; a w_fuel_behind without them is a config error."""
    with reported("platoon.pattern"):
        k = humans_behind(tc.platoon.pattern)
    if not k:
        if tc.reward.w_fuel_behind:
            fail(
                "reward.w_fuel_behind: the string term needs human drivers behind the car in training: "
                "platoon.pattern='av human*<n>'"
            )
        return None
    return platoon_driver(tc.platoon)


def make_logger(lcfg, out: Path, name: str, config: dict, sweep: dict | None = None):
    """The run's logger (``logger.backend``): TorchRL's CSV or wandb logger, or None. ``sweep``: the run's
    place in its sweep (``common.sweep_identity``): its wandb group (``logger.group`` or the sweep's), its
    name (the run's name and its overrides) and the overrides in its wandb config. Each wandb run is a run
    of its own in the process (a population's members: one each)."""
    sweep = sweep or {}
    if lcfg.backend == "none":
        return None
    if lcfg.backend == "csv":
        return get_logger("csv", logger_name=str(out / "logs"), experiment_name=name)
    os.environ.setdefault("WANDB_SILENT", "true")  # wandb (the choices are checked by config.validate)
    if lcfg.mode == "offline":
        os.environ["WANDB_MODE"] = "offline"
    return get_logger(
        "wandb",
        logger_name=str(out),
        experiment_name=f"{name}[{sweep['label']}]" if sweep.get("label") else name,
        wandb_kwargs={
            "offline": lcfg.mode == "offline",
            "mode": lcfg.mode,
            "project": lcfg.project,
            "group": lcfg.group or sweep.get("group"),
            "config": {**config, **({"overrides": sweep["overrides"]} if "overrides" in sweep else {})},
            "log_env_packages": False,
            "reinit": "create_new",
        },
    )


class StopOnSignal:
    """While active, SIGINT / SIGTERM / SIGUSR2 ask ``trainer`` to stop at the end of its batch (a
    second signal: at once, without saving). On exit the previous handlers are back; ``signum`` is the
    signal that stopped the run (None: none)."""

    def __init__(self, trainer: Trainer):
        self.trainer, self.signum, self.previous = trainer, None, {}

    def _handle(self, signum, frame):
        if self.signum is not None:  # the second one: stop now (last.pt of the last validation stays)
            raise KeyboardInterrupt
        self.signum = signum
        self.trainer.stop_requested = True
        print(
            f"\n[eco_torchrl] {signal.Signals(signum).name}: stopping at the end of this batch, saving last.pt",
            flush=True,
        )

    def __enter__(self):
        for s in STOP_SIGNALS:
            try:
                self.previous[s] = signal.signal(s, self._handle)
            except ValueError:  # not the main thread (e.g. a launcher's worker thread): no handler
                pass
        return self

    def __exit__(self, *exc):
        for s, h in self.previous.items():
            signal.signal(s, h)
        return False


def _resume_config(cfg, resume: str):
    """The saved config of the run in ``resume`` (only episodes= may change it)."""
    last = Path(resume) / "last.pt"
    if not last.is_file():
        fail(f"resume={resume}: no last.pt there (a run dir written by train.py is expected)")
    given = cli_overrides()
    ignored = [o for o in given if override_key(o).split(".")[0] not in ("resume", "episodes", "hydra")]
    if ignored:
        fail(
            f"resume: a resumed run keeps its own config; only episodes=N may be given with resume=, "
            f"not {' '.join(ignored)}"
        )
    with reported():
        s = load_checkpoint(last)
    if s.get("retired"):  # (rl/checkpoint.py: migrate)
        fail(
            f"resume={resume}: trained with {', '.join(f'{k}={v}' for k, v in s['retired'].items())}, retired since: "
            "it cannot be resumed (its policy still evaluates: evaluate.py checkpoint=<run dir>)"
        )
    with reported():
        saved = OmegaConf.merge(OmegaConf.structured(TrainConfig), s["config"])
    if any(override_key(o) == "episodes" for o in given):
        saved.episodes = cfg.episodes  # the budget may be extended on resume; else the run's own
    return checked(saved)


def _unfinished_run(out: Path, cfg) -> bool:
    """``out`` holds a run of this very config that stopped before its end (no metrics.json): a
    requeued job, started again in its own run dir, then resumes it."""
    last = out / "last.pt"
    if not last.is_file() or (out / "metrics.json").is_file():
        return False
    with reported():
        saved = load_checkpoint(last)["config"]
    mine = OmegaConf.to_container(cfg, resolve=True)
    if {k: v for k, v in saved.items() if k != "resume"} != {k: v for k, v in mine.items() if k != "resume"}:
        fail(
            f"hydra.run.dir: {out} holds an unfinished run of another config (its last.pt): continue it with "
            f"resume={out}, or train into another run dir"
        )
    return True


def run_training(cfg) -> dict:
    """``python train.py``: the run of ``cfg`` into its run dir (``resume=<run dir>``, or a run dir that
    holds this very run unfinished: continued from its last.pt), a population of one."""
    checked(cfg)
    out = run_dir()
    resume = cfg.resume
    if resume:
        cfg, out = _resume_config(cfg, resume), Path(resume)
    elif _unfinished_run(out, cfg):
        resume = str(out)
        print(f"[eco_torchrl] {out} holds this run, stopped at its last.pt: resuming it")
    if resume:
        print(f"[eco_torchrl] resuming {Path(resume) / 'last.pt'} (its own config; episodes={cfg.episodes})")
    return train_members([cfg], [out], out, [sweep_identity()], resume=bool(resume))[0]


def selected(out: Path) -> Path:
    """The checkpoint a run reports on: its best.pt (its last.pt before any validation)."""
    best = out / "best.pt"
    return best if best.is_file() else out / "last.pt"


def finish_run(
    tc, splits, out: Path, P, mixture, logger, generalized: dict | None = None, driven: tuple | None = None
) -> dict:
    """The end of a run (alone or a population's member): the test rows of best.pt beside the humans and
    IDM (``driven``: their trajectories, already driven for a population), the training block, the
    generalization report (``generalized``: already made, a population's member's), metrics.json and
    table.md (timing.json: the caller's, ``write_timing``)."""
    policy = selected(out)
    result = compare_models(tc, splits, splits.test, FINAL_BASELINES, policy, driven=driven)
    result["training"] = {
        "algo": tc.agent.algo,
        "seed": tc.seed,
        "episodes": P.episodes,
        "frames": P.frames,
        "updates": P.updates,
        "train_collisions": P.collisions,
        "best_episode": P.best_episode,
        "selected_by": "validation",
        "selection_score": SCORE_RULE,
        # validation score of best.pt (null before any validation): the objective of sweeps/optuna.yaml
        "best_val_score": P.best_score if P.best_episode >= 0 else None,
        "stopped_early": P.stopped_early,
        "n_train_events": len(splits.train),
        "n_val_events": len(splits.val),
        "validation": P.val_log,
    }
    if mixture is not None:
        result["training"]["mixture"] = mixture.describe()
    if generalized is not None:
        result["generalization"] = generalized
    write_outputs(out, result, gen.markdown(result["generalization"]) if "generalization" in result else "")
    if logger is not None:
        for k, v in result["models"]["ecofollower"].items():
            if isinstance(v, (int, float)):
                logger.log_scalar(f"test/{k}", float(v), step=P.frames)
    if logger is not None and hasattr(getattr(logger, "experiment", None), "finish"):
        logger.experiment.finish()  # close the wandb run (offline: ready for `wandb sync`)
    print(markdown_table(result))
    print(f"[eco_torchrl] run dir: {out} (metrics.json, table.md, training_curve.png, best.pt, last.pt)")
    return result


def write_timing(out: Path, timing: dict, population: int, final_s: float) -> None:
    """timing.json: the wall times, beside metrics.json (which stays identical for the same config and
    seed): the trainer's parts (``params.WALL_PARTS``), and ``final_evaluation``, the test rows and the
    generalization report after training. A population's member has the population's (shared by its
    members) and its size."""
    (out / "timing.json").write_text(
        json.dumps(
            {
                **{k: round(v, 2) for k, v in timing.items()},
                "final_evaluation": round(final_s, 2),
                **({"population": population} if population > 1 else {}),
            },
            indent=1,
        )
    )


def population_key(cfg) -> str:
    """What a population's members must share: the config without the keys a member may vary (the seed,
    the reward weights ``WEIGHTS``, the run's name) and without hydra's own node; a run of an
    algorithm that cannot form populations (CrossQ) has a key of its own."""
    c = OmegaConf.to_container(cfg, resolve=True)
    c.pop("hydra", None)
    if not algorithm_class(c.get("agent", {}).get("algo", "ddpg")).population:  # (CrossQ): alone
        return json.dumps(c, sort_keys=True, default=str)
    for k in POPULATION_KEYS:
        c.pop(k, None)
    for w in WEIGHTS:
        c.get("reward", {}).pop(w, None)
    return json.dumps(c, sort_keys=True, default=str)


def run_population(cfgs: list, dirs: list, group_dir: Path, sweeps: list | None = None) -> list[dict]:
    """Train the runs of ``cfgs`` (configs that differ only in the seed and the reward weights:
    ``population_key``) as one population, each into its run dir of ``dirs`` exactly as a run alone writes
    it; ``group_dir`` holds the population's last.pt and replay buffer (a started population resumes from
    it); ``sweeps``: each run's place in its sweep (``common.sweep_identity``: its wandb group and name).
    Returns each run's result."""
    cfgs = [checked(c) for c in cfgs]
    if len({population_key(c) for c in cfgs}) > 1:
        fail(
            "a population's runs may differ only in seed and reward weights "
            f"({', '.join(WEIGHTS)}); these differ in more"
        )
    group_dir = Path(group_dir)
    resume = (group_dir / "last.pt").is_file()
    if resume:
        print(f"[eco_torchrl] resuming the population in {group_dir} (its last.pt)")
    return train_members(cfgs, dirs, group_dir, sweeps, resume=resume)


def train_members(cfgs: list, dirs: list, group_dir: Path, sweeps: list | None, resume: bool) -> list[dict]:
    """The one run path: the checked configs ``cfgs`` trained as one population (a run alone: a population of
    one, whose run dir is ``group_dir``), each member into its run dir of ``dirs`` (config.yaml, checkpoints,
    episodes.csv, validation.json, training_curve.png, metrics.json, table.md, timing.json); ``group_dir``
    holds the population's last.pt and replay buffer, read back with ``resume``. A stop signal saves
    last.pt at the end of the batch and exits 128 + signal (a second one: at once, without saving)."""
    torch.set_flush_denormal(True)  # denormal floats (tiny late-training values) slow CPU updates several-fold
    tcs = [typed(c) for c in cfgs]
    for tc in tcs:
        check_fuel_config(tc)
    tc0 = tcs[0]
    if tc0.threads:
        torch.set_num_threads(tc0.threads)
    with reported():
        splits = build_splits(tc0.data)
    print(f"[eco_torchrl] {splits.describe()}")
    group_dir = Path(group_dir)
    group_dir.mkdir(parents=True, exist_ok=True)
    members = []
    for cfg, tc, d, sweep in zip(cfgs, tcs, dirs, sweeps or [None] * len(cfgs)):
        d = Path(d)
        d.mkdir(parents=True, exist_ok=True)
        if not (resume and (d / "config.yaml").is_file()):
            (d / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
        config = OmegaConf.to_container(cfg, resolve=True)
        members.append(Member(tc.seed, tc.reward, d, config, make_logger(tc.logger, d, tc.name, config, sweep)))
    with reported():  # (e.g. an agent.demo_oracle that is not the training events')
        trainer = Trainer(tc0, splits, group_dir, members=members, drivers=drivers_of(tc0), curves=write_curves)
    with reported():
        if resume:
            trainer.load(group_dir / "last.pt")
        with StopOnSignal(trainer) as stop:
            try:
                progress = trainer.train(progress_bar=tc0.logger.progress)
            except KeyboardInterrupt:  # a second signal: stop now, keep the last validation's last.pt
                print(
                    f"\n[eco_torchrl] stopped at episode {trainer.progress[0].episodes} without saving; run the same "
                    f"command again to resume from the last validation (resume={group_dir})"
                )
                raise SystemExit(130) from None
    if stop.signum is not None:  # the trainer saved last.pt at the end of its batch
        trainer.write_curves()
        print(
            f"[eco_torchrl] {signal.Signals(stop.signum).name} at episode {progress[0].episodes}: last.pt saved in "
            f"{group_dir}; continue with resume={group_dir} (or start the same command in the same run dir)",
            flush=True,
        )
        previous = stop.previous.get(stop.signum)
        if stop.signum != signal.SIGINT and callable(previous):
            previous(stop.signum, None)  # e.g. submitit's SIGUSR2 handler: requeue the job
        raise SystemExit(128 + stop.signum)
    t0 = time.perf_counter()
    driven = baseline_trajectories(tc0, splits.test, FINAL_BASELINES)  # the humans and IDM once for all members
    blocks = [None] * len(members)
    if tc0.generalization:  # every member's report in one batch (IDM driven once)
        if len(members) > 1:
            print(f"[eco_torchrl] the generalization reports of the {len(members)} members, in one batch", flush=True)
        blocks = member_generalization(
            tc0,
            [selected(m.run_dir) for m in members],
            [tc.reward for tc in tcs],
            f"{tc0.data.source} test",
            splits.test,
        )
    results = [
        finish_run(tc, splits, m.run_dir, P, trainer.mixture, m.logger, generalized=b, driven=driven)
        for tc, m, P, b in zip(tcs, members, progress, blocks)
    ]
    final_s = time.perf_counter() - t0
    for m in members:  # the whole population's final evaluation
        write_timing(m.run_dir, trainer.timing, len(members), final_s)
    if len(members) > 1:
        print(f"[eco_torchrl] the final evaluation of the {len(members)} members took {final_s:.0f} s", flush=True)
    return results
