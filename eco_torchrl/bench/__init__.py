"""Benchmarks (wall times and ratios measured in one run; never timed unit tests).

    python -m eco_torchrl.bench idm   [hydra overrides]   IDM simulation + all metrics on the test split
    python -m eco_torchrl.bench env   [hydra overrides]   env vehicle-steps/s vs a per-event Python loop
    python -m eco_torchrl.bench train [--update-only] [hydra overrides]   update vs plain torch (ratio, last line), a training run's wall split
    python -m eco_torchrl.bench oracle [--events N] [hydra overrides]   oracle solve time: IPOPT (oracle.n_jobs) and torch
    python -m eco_torchrl.bench mpc   [hydra overrides]   MPC time per env step: one batched QP vs a per-event loop
    python -m eco_torchrl.bench env --profile    one step's cost per batch size: physics share, aten ops, recompiles
    python -m eco_torchrl.bench population [--members P] [hydra overrides]   a population of 15 vs one member alone
    python -m eco_torchrl.bench peers [hydra overrides]   the project's learner vs Stable-Baselines3's TD3 and SAC on one machine
    python -m eco_torchrl.bench evaluation --run DIR [hydra overrides]   a default run's 12 validations and its final test evaluation, on DIR's best.pt
    python -m eco_torchrl.bench all     (idm, env, train, mpc; the oracle, population and peers benches take minutes, run them alone)

Defaults to data=ngsim when the real data is found, else the synthetic events.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.profiler import ProfilerActivity, profile

from ..apps.common import reported, subcommand, tool, typed
from ..apps.config import compose
from ..apps.evaluate import baseline_trajectories, compare_models, member_generalization
from ..apps.train import FINAL_BASELINES, selected
from ..control.mpc import BatchedMPC, mpc_policy
from ..control.oracle.problem import Rules
from ..control.oracle.solve import event_fuel_ml, solve
from ..control.oracle.trajectories import replay
from ..data import build_splits
from ..data.loaders import ENV_VAR
from ..env import CarFollowingEnv
from ..env import car_following as cf
from ..env.policies import idm_policy
from ..env.rollout import eval_env, idm_trajectories, metrics_of
from ..params import WALL_PARTS
from ..physics.fuel import A_MAX, A_MIN, VT_MICRO_NEG, VT_MICRO_POS
from ..physics.reward import RewardParams
from ..report.training import write_curves
from ..rl.builders import make_collector
from ..rl.trainer import Trainer
from ..rl.update import compile_settings


def _cfg(name: str, overrides: list[str]):
    if not any(o.startswith("data=") for o in overrides):
        d = os.environ.get(ENV_VAR) or "../shared/data/ngsim"
        if os.path.isfile(os.path.join(d, "zhu2020_testSet.mat")):
            overrides = ["data=ngsim", *overrides]
    with reported():
        return typed(compose(name, overrides))  # a bad value: one error line, exit 2


def bench_idm(overrides: list[str]) -> dict:
    cfg = _cfg("evaluate", overrides)
    es = build_splits(cfg.data).test
    p = cfg.idm
    idm_trajectories(es, p, cfg.env)  # warm-up
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        m = metrics_of(idm_trajectories(es, p, cfg.env), cfg.env)
        times.append(time.perf_counter() - t0)
    best = min(times)
    print(f"data: {es.source}, {len(es)} test events, {es.n_steps} steps, torch threads {torch.get_num_threads()}")
    print(f"IDM simulation + all metrics: best {best:.3f} s, median {sorted(times)[2]:.3f} s of 5 (goal < 0.5 s)")
    print(f"  (collisions {m['collisions']}, fuel mean {m['fuel_mean']:.3f} mL/s)")
    return {"idm_metrics_s": best}


class PerEventLoop:
    """A per-event Python environment in the style of the authors' earlier code:
    one event, numpy/Python scalars, the same update, reward and VT-Micro fuel."""

    def __init__(self, event: np.ndarray, reward_p, dt=0.1, a_min=-2.0, a_max=2.0, v_min=0.01):
        self.ev, self.p, self.dt, self.a_min, self.a_max, self.v_min = event, reward_p, dt, a_min, a_max, v_min
        self.K = (np.array(VT_MICRO_POS), np.array(VT_MICRO_NEG))
        self.fa = (A_MIN, A_MAX)

    def reset(self):
        self.t = 0
        self.gap, self.v, self.rel = float(self.ev[0, 0]), float(self.ev[0, 1]), float(self.ev[0, 2])
        self.a_prev = 0.0
        return np.array([self.v, self.gap, self.rel])

    def fuel(self, v, a):
        a = min(max(a, self.fa[0]), self.fa[1]) * 3.6
        v = v * 3.6
        K = self.K[0] if a >= 0 else self.K[1]
        return 1000.0 * math.exp(np.array([1, v, v * v, v**3]) @ K @ np.array([1, a, a * a, a**3]))

    def step(self, a):
        p, dt = self.p, self.dt
        a = min(max(a, self.a_min), self.a_max)
        fuel = self.fuel(self.v, a)
        v = max(self.v + a * dt, self.v_min)
        rel = self.ev[self.t + 1, 3] - v
        gap = self.gap + 0.5 * dt * (self.rel + rel)
        ttc = -gap / rel if rel != 0 else math.inf
        f_ttc = math.log(max(ttc, p.ttc_eps) / p.ttc_threshold) if 0 <= ttc <= p.ttc_threshold else 0.0
        h = gap / max(v, 1e-6)
        f_h = (
            (
                math.exp(-((math.log(h) - p.headway_mu) ** 2) / (2 * p.headway_sigma**2))
                / (h * p.headway_sigma * math.sqrt(2 * math.pi))
            )
            if 0 < h <= p.headway_max
            else -1.0
        )
        jerk = (a - self.a_prev) / dt
        collision = gap < 0
        r = (
            p.w_ttc * f_ttc
            + p.w_headway * f_h
            - p.w_fuel * fuel / p.fuel_scale
            - p.w_jerk * jerk * jerk / p.jerk_scale
            - p.collision_penalty * collision
        )
        self.v, self.gap, self.rel, self.a_prev, self.t = v, gap, rel, a, self.t + 1
        done = collision or self.t >= len(self.ev) - 1
        return np.array([v, gap, rel]), r, done


def profile_env_step(es, cfg, sizes=(1, 1024, 65536), steps: int = 30) -> list[dict]:
    """What one step of the env's step API costs at each batch size B: its wall time, the share spent in
    the physics (``env.car_following.transition``, the pure tensor function) against the rest (TorchRL's
    and TensorDict's per-step work, the resets, the recorders), and the aten operators it launches (the
    top-level ones: each a kernel on CPU), from ``torch.profiler``; then the same step under ``env.compile``,
    with the graphs torch._dynamo captured during the warm-up and after it (a graph after the warm-up is a
    recompilation) and its graph-break reasons."""
    out = []
    for B in sizes:
        row = {"B": B}
        for comp in (False, True):
            torch._dynamo.reset()
            counters = torch._dynamo.utils.counters
            counters.clear()
            env_cfg = dataclasses.replace(cfg.env, compile=comp)
            env = CarFollowingEnv(es, cfg.reward, env_cfg, batch_size=B, mode="train", seed=0)
            acts = torch.rand(steps + 8, B, 1) * 4 - 2  # (the warm-up's 8, then the timed steps)
            td = env.reset()
            for i in range(8):  # warm-up (and the compilation)
                td["action"] = acts[i]
                _, td = env.step_and_maybe_reset(td)
            warm_graphs = int(counters["stats"]["unique_graphs"])
            inner, spent = cf.transition, [0.0]
            if not comp:  # (a timer inside the compiled step would break its graph)
                cf.transition = _timed(inner, spent)
            try:
                t0 = time.perf_counter()
                for i in range(steps):
                    td["action"] = acts[8 + i]
                    _, td = env.step_and_maybe_reset(td)
                wall = (time.perf_counter() - t0) / steps
            finally:
                cf.transition = inner
            key = "compiled" if comp else "eager"
            row[f"{key}_ms"] = wall * 1e3
            if comp:
                row["graphs_in_warmup"] = warm_graphs
                row["graphs_after_warmup"] = int(counters["stats"]["unique_graphs"]) - warm_graphs
                row["graph_breaks"] = dict(counters["graph_break"])
                continue
            row["physics_share"] = spent[0] / steps / wall
            with profile(activities=[ProfilerActivity.CPU]) as prof:
                for i in range(5):
                    td["action"] = acts[i]
                    _, td = env.step_and_maybe_reset(td)
            top = [e for e in prof.events() if e.name.startswith("aten::") and not _aten_parent(e)]
            row["aten_ops_per_step"] = len(top) / 5
        out.append(row)
        print(
            f"B = {B:6d}: eager {row['eager_ms']:.3f} ms per step ({row['physics_share']:.0%} in the physics), "
            f"{row['aten_ops_per_step']:.0f} aten ops per step; compiled {row['compiled_ms']:.3f} ms, "
            f"{row['graphs_in_warmup']} graphs in the warm-up, {row['graphs_after_warmup']} after it (recompiles)",
            flush=True,
        )
        for reason, n in sorted(row["graph_breaks"].items(), key=lambda kv: -kv[1])[:3]:
            print(f"    graph break x{n}: {reason.splitlines()[0][:160]}")
    return out


def _timed(fn, spent: list):
    """``fn`` that adds its wall time to ``spent[0]``."""

    def timed(*a, **k):
        t = time.perf_counter()
        r = fn(*a, **k)
        spent[0] += time.perf_counter() - t
        return r

    return timed


MATMULS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")


def update_matmul_ms(tr, frames: int, batches: int = 3) -> tuple[float, float]:
    """(wall ms per update, of it ms in matrix products) of ``tr``'s training updates as the loop runs them
    (``update_batch``): the wall timed plainly, the matrix products' own CPU time (``MATMULS``, the
    compiled update's extern kernels) from ``torch.profiler`` over as many batches after."""
    tr.update_batch(frames)
    n = batches * tr.cfg.agent.updates_per_batch
    t0 = time.perf_counter()
    for _ in range(batches):
        tr.update_batch(frames)
    wall = (time.perf_counter() - t0) / n
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(batches):
            tr.update_batch(frames)
    mm = sum(e.self_cpu_time_total for e in prof.key_averages() if e.key in MATMULS) / 1e6 / n
    return wall * 1e3, mm * 1e3


def _aten_parent(event) -> bool:
    p = event.cpu_parent
    while p is not None:
        if p.name.startswith("aten::"):
            return True
        p = p.cpu_parent
    return False


def bench_env(overrides: list[str]) -> dict:
    """``--profile``: the cost of one step per batch size instead (``profile_env_step``)."""
    prof = "--profile" in overrides
    overrides = [o for o in overrides if o != "--profile"]
    cfg = _cfg("evaluate", overrides)
    es = build_splits(cfg.data).train
    rp = RewardParams.from_cfg(cfg.reward)
    print(f"data: {es.source} (train split, {len(es)} events); torch threads {torch.get_num_threads()}")
    if prof:
        return {"profile": profile_env_step(es, cfg)}

    # (a) per-event Python loop, random actions
    rng = np.random.default_rng(0)
    arrays = es.arrays()
    n, t0, k = 0, time.perf_counter(), 0
    while time.perf_counter() - t0 < 2.0:
        env = PerEventLoop(arrays[k % len(arrays)], rp)
        env.reset()
        done = False
        while not done:
            _, _, done = env.step(float(rng.uniform(-2, 2)))
            n += 1
        k += 1
    ref_rate = n / (time.perf_counter() - t0)
    rows = [("per-event Python loop", 1, ref_rate, float("nan"))]

    # (b) the batched env through TorchRL's step API (step_and_maybe_reset) and env.rollout: eager, and
    # env.compile=true (the step and its partial resets compiled: the graphs compiled after the warm-up counted)
    runs = [(B, False) for B in (1, 64, 1024, 8192, 65536)] + [(B, True) for B in (1, 1024, 65536)]
    recompiles = {}
    for B, comp in runs:
        env_cfg = dataclasses.replace(cfg.env, compile=comp)
        env = CarFollowingEnv(es, cfg.reward, env_cfg, batch_size=B, mode="train", seed=0)
        steps = max(20, min(2000, int(2e6 // B)))
        actions = torch.rand(steps, B, 1) * 4 - 2
        td = env.reset()
        t_warm = time.perf_counter()
        for i in range(5):  # compiling happens here
            td["action"] = actions[i % steps]
            _, td = env.step_and_maybe_reset(td)
        env.rollout(2, break_when_any_done=False, auto_reset=False, tensordict=td.clone())  # (its last step: env.step)
        graphs = int(torch._dynamo.utils.counters["stats"]["unique_graphs"])
        if comp:
            print(f"  (env.compile at B={B}: {time.perf_counter() - t_warm:.1f} s of warm-up, not timed)")
        t0 = time.perf_counter()
        for i in range(steps):
            td["action"] = actions[i]
            _, td = env.step_and_maybe_reset(td)
        step_rate = steps * B / (time.perf_counter() - t0)
        rsteps = max(10, steps // 4)
        t0 = time.perf_counter()
        env.rollout(rsteps, break_when_any_done=False)  # random actions from the action spec
        roll_rate = rsteps * B / (time.perf_counter() - t0)
        if comp:
            recompiles[B] = int(torch._dynamo.utils.counters["stats"]["unique_graphs"]) - graphs
        rows.append(("CarFollowingEnv" + (" env.compile" if comp else ""), B, step_rate, roll_rate))
    print(
        f"{'implementation':32s} {'B':>6s} {'step API veh-steps/s':>22s} {'rollout veh-steps/s':>20s} {'speedup':>8s}"
    )
    for name, B, r1, r2 in rows:
        r2s = f"{r2:20,.0f}" if r2 == r2 else f"{'-':>20s}"
        print(f"{name:32s} {B:6d} {r1:22,.0f} {r2s} {r1 / ref_rate:7.1f}x")
    eager = {B: r1 for name, B, r1, _ in rows if name == "CarFollowingEnv"}
    for name, B, r1, r2 in rows:
        if name.endswith("env.compile"):
            print(
                f"env.compile vs eager at B={B}: {r1 / eager[B]:.2f}x; rollout / step API {r2 / r1:.2f}; "
                f"{recompiles[B]} graphs compiled after the warm-up"
            )
    drives = bench_drive(es, cfg, rows)
    best = max(rows[1:], key=lambda r: r[2])
    ratio = best[2] / ref_rate
    print(f"env speedup vs per-event loop: {ratio:.1f}x")
    return {"env_speedup": ratio, "best_B": best[1], "recompiles": recompiles, "drive": drives}


def bench_drive(es, cfg, rows: list, sizes=(1024, 65536)) -> dict:
    """The project's own rollout, the loop evaluation and validation run (``CarFollowingEnv.drive``): IDM
    drives every event of ``es`` R times (R env replicas, R x N slots as near each size in ``sizes`` as N
    allows), eager. Its rate counts the steps of the events (not of the slots left idle once their event
    ended), over the wall of the whole drive, reset included; the ratio is against the eager step API's at
    the nearest batch size of ``rows``."""
    steps = int(es.length.sum())
    eager = {B: r1 for name, B, r1, _ in rows if name == "CarFollowingEnv"}
    out = {}
    for size in sizes:
        R = max(1, round(size / len(es)))
        env = CarFollowingEnv(es, cfg.reward, cfg.env, batch_size=len(es), mode="eval", record=True, replicas=R)
        policy, max_steps = idm_policy(), int(es.length.max()) + 2
        env.drive(policy, max_steps)  # (warm-up)
        t0 = time.perf_counter()
        assert env.drive(policy, max_steps), "drive did not finish every event"
        rate = R * steps / (time.perf_counter() - t0)
        near = min(eager, key=lambda b: abs(b - R * len(es)))
        print(
            f"drive (evaluation's loop, IDM), B={R * len(es)}: {rate:,.0f} vehicle-steps/s of the events; "
            f"vs the step API at B={near}: {rate / eager[near]:.2f}"
        )
        out[R * len(es)] = {"rate": rate, "vs_step_api": rate / eager[near]}
    return out


def plain_torch_update(
    obs_dim: int,
    act_dim: int,
    hidden: list,
    batch: int,
    a_max: float,
    lr_actor: float,
    lr_critic: float,
    gamma: float,
    tau: float,
    grad_clip: float = 0.0,
    compiled: bool = False,
):
    """The reference: a plain-torch DDPG update of the same networks and batch (critic step, actor
    step, each network's gradients clipped at ``grad_clip`` as the project's, Adam, Polyak averaging), on a
    batch drawn from a plain tensor store like the buffer's: eager
    with Adam's defaults, or (``compiled``) the whole of it under one ``torch.compile`` (its Adam with
    tensor learning rates, as the project's): the limit for this update."""

    def mlp(i, o):
        layers, w = [], i
        for h in hidden:
            layers += [nn.Linear(w, h), nn.ReLU()]
            w = h
        return nn.Sequential(*layers, nn.Linear(w, o))

    actor, critic = mlp(obs_dim, act_dim), mlp(obs_dim + act_dim, 1)
    actor_t, critic_t = copy.deepcopy(actor), copy.deepcopy(critic)
    lr = (lambda x: torch.tensor(x)) if compiled else float  # noqa: E731
    kw = {"foreach": False} if compiled else {}
    opt_a = torch.optim.Adam(actor.parameters(), lr(lr_actor), **kw)
    opt_c = torch.optim.Adam(critic.parameters(), lr(lr_critic), **kw)
    n = 100_000
    store = [
        torch.randn(n, obs_dim),
        torch.rand(n, act_dim),
        torch.randn(n, 1),
        torch.randn(n, obs_dim),
        torch.zeros(n, 1),
    ]

    def update():
        idx = torch.randint(0, n, (batch,))
        o, a, r, o2, d = (x[idx] for x in store)
        with torch.no_grad():
            y = r + gamma * (1 - d) * critic_t(torch.cat([o2, a_max * torch.tanh(actor_t(o2))], -1))
        lq = (critic(torch.cat([o, a], -1)) - y).pow(2).mean()
        opt_c.zero_grad()
        lq.backward()
        if grad_clip > 0:
            nn.utils.clip_grad_norm_(critic.parameters(), grad_clip)
        opt_c.step()
        la = -critic(torch.cat([o, a_max * torch.tanh(actor(o))], -1)).mean()
        opt_a.zero_grad()
        la.backward()
        if grad_clip > 0:
            nn.utils.clip_grad_norm_(actor.parameters(), grad_clip)
        opt_a.step()
        with torch.no_grad():
            for net, tgt in ((actor, actor_t), (critic, critic_t)):
                for p, pt in zip(net.parameters(), tgt.parameters()):
                    pt.lerp_(p, tau)

    if not compiled:
        return update
    step = torch.compile(update)

    def whole():
        with compile_settings():  # the project's compiler settings (rl/update.py): the backward traced too
            return step()

    return whole


def _paired_rates(fn, ref, rounds: int = 15, n: int = 40, warm: int = 20) -> tuple[float, float, list]:
    """``fn`` and ``ref`` timed in alternating rounds of ``n`` calls each, so that a machine whose speed
    drifts slows both alike: (fn's calls per second, ref's, each round's ratio fn/ref), the rates the
    medians over the rounds."""
    for _ in range(warm):
        fn()
        ref()
    t_fn, t_ref = [], []
    for _ in range(rounds):
        for f, out in ((fn, t_fn), (ref, t_ref)):
            t0 = time.perf_counter()
            for _ in range(n):
                f()
            out.append((time.perf_counter() - t0) / n)
    ratios = [r / f for f, r in zip(t_fn, t_ref)]
    return 1 / statistics.median(t_fn), 1 / statistics.median(t_ref), ratios


def run_train(overrides: list[str], data: str, run_dir: Path, label: str = "training run") -> tuple[float, dict, dict]:
    """``python train.py <overrides>`` as a user runs it (imports, data, wandb offline, final test evaluation
    included) into ``run_dir`` (``data=ngsim`` added when the bench's own data, ``data``, is the real one):
    (its wall s, its timing.json, its metrics.json)."""
    root = Path(__file__).resolve().parents[2]
    given = [o for o in overrides if o.startswith("data=")] or (["data=ngsim"] if data.startswith("ngsim") else [])
    rest = [o for o in overrides if not o.startswith("data=")]
    cmd = [sys.executable, "train.py", *given, *rest, "logger.progress=false", f"hydra.run.dir={run_dir}"]
    print(f"{label}: python {' '.join(cmd[1:-1])} ...", flush=True)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=root, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"the training run failed:\n{p.stderr[-2000:]}")
    return wall, json.loads((run_dir / "timing.json").read_text()), json.loads((run_dir / "metrics.json").read_text())


def bench_train(overrides: list[str]) -> dict:
    """The project's update (``rl/update.py``: TorchRL's loss, the backward, the clipping, Adam and the target
    update compiled whole), as the training loop runs it (a batch's updates on samples drawn at once),
    against a plain-torch update of the same networks and batch, eager and compiled whole, measured in
    this run; then the training command itself
    (``python train.py <overrides>``, ``episodes=N`` to shorten it) with the split of its wall time
    from its timing.json. ``--update-only``: the update's ratios alone (a quick A/B of two trees)."""
    update_only = "--update-only" in overrides
    overrides = [o for o in overrides if o != "--update-only"]
    cfg = _cfg("config", ["logger=none", *overrides])
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    a = cfg.agent
    t_data = time.perf_counter()
    sp = build_splits(cfg.data)
    t_data = time.perf_counter() - t_data
    print(
        f"data: {sp.data}; torch threads {torch.get_num_threads()}; agent {a.algo}, "
        f"{list(a.actor_hidden)}/{list(a.critic_hidden)}, batch {a.batch_size}, compile={a.compile}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        tr = Trainer(cfg, sp, tmp)
        col = iter(make_collector(tr.env, tr.collect_policy, a))
        for _ in range(max(1, -(-a.batch_size * 4 // a.frames_per_batch))):
            tr.buffer.extend(tr.replay_batch(next(col)))
        t_first = time.perf_counter()
        tr.update()  # compiles (once per process; an algorithm with delayed actor steps: twice)
        tr.update()
        t_first = time.perf_counter() - t_first
        obs_dim = tr.env.observation_spec["observation"].shape[-1]
        args = (
            obs_dim,
            tr.env.action_spec.shape[-1],
            list(a.actor_hidden),
            a.batch_size,
            float(cfg.env.a_max),
            a.lr_actor,
            a.lr_critic,
            a.gamma,
            a.tau,
            a.grad_clip,
        )
        print(f"first update (torch.compile): {t_first:.1f} s", flush=True)
        # the loop's own path: a batch's updates_per_batch updates (their samples drawn at once), against as
        # many reference updates
        U = a.updates_per_batch
        project = lambda: tr.update_batch(a.warmup_frames)  # noqa: E731

        def times(ref):
            return lambda: [ref() for _ in range(U)]

        ups, ref_ups, ratios = _paired_rates(project, times(plain_torch_update(*args)), n=2, warm=2)
        ups, ref_ups = ups * U, ref_ups * U
        print(f"project update: {ups:8.0f} updates/s ({1e3 / ups:.2f} ms)")
        print(f"plain torch:    {ref_ups:8.0f} updates/s ({1e3 / ref_ups:.2f} ms)")
        print(
            f"(medians of {len(ratios)} alternating rounds; the rounds' ratios {min(ratios):.2f}-{max(ratios):.2f}, "
            f"median {statistics.median(ratios):.2f})"
        )
        t_first = time.perf_counter()
        whole = plain_torch_update(*args, compiled=True)
        with warnings.catch_warnings():  # (its tracing reads a non-leaf's .grad in torch's own optimiser code)
            warnings.filterwarnings("ignore", message=".*grad attribute of a Tensor that is not a leaf")
            whole()
        print(f"plain torch compiled whole: first call {time.perf_counter() - t_first:.1f} s", flush=True)
        _, whole_ups, whole_ratios = _paired_rates(project, times(whole), n=2, warm=2)
        whole_ups *= U
        print(f"plain torch, compiled whole: {whole_ups:8.0f} updates/s ({1e3 / whole_ups:.2f} ms)")
        print(
            f"(the rounds' ratios {min(whole_ratios):.2f}-{max(whole_ratios):.2f}, "
            f"median {statistics.median(whole_ratios):.2f})"
        )
    result = {
        "ratio_vs_compiled": statistics.median(whole_ratios),
        "updates_per_s": ups,
        "plain_updates_per_s": ref_ups,
        "ratio": statistics.median(ratios),
        "round_ratios": ratios,
    }
    if update_only:
        _print_update_ratios(result)
        return result
    # the real command, as a user runs it
    with tempfile.TemporaryDirectory() as tmp:
        wall, tm, met = run_train(overrides, sp.data, Path(tmp))
        tr_info = met["training"]
    other = wall - sum(tm.get(k, 0.0) for k in (*WALL_PARTS, "final_evaluation"))
    print(
        f"training run wall {wall:.1f} s ({tr_info['episodes']} episodes, {tr_info['frames']:,} frames, "
        f"{tr_info['updates']:,} updates): "
        + ", ".join(
            f"{k} {v:.1f} s"
            for k, v in (
                ("start-up", tm["startup"]),
                ("collector/env", tm["collect"]),
                ("episode records, buffer extend, logging", tm.get("extend_log", 0.0)),
                ("updates (incl. compile)", tm["update"]),
                ("validation", tm["validate"]),
                ("checkpoints", tm["checkpoint"]),
                ("final test evaluation", tm.get("final_evaluation", 0.0)),
                ("imports, data, logger", other),
            )
        )
    )
    if all(o.startswith(("data=", "threads=", "agent.compile=")) for o in overrides):
        print(f"default run wall: {wall:.1f} s (goal <= 150 s)")
    _print_update_ratios(result)
    return {**result, "train_wall_s": wall, "timing": tm}


def _print_update_ratios(result: dict) -> None:
    """``bench train``'s last two lines: the update against plain torch compiled whole, and eager."""
    print(f"update throughput vs plain torch compiled whole: {result['ratio_vs_compiled']:.2f} (goal >= 0.9)")
    print(f"update throughput vs plain torch: {result['ratio']:.2f} (goal >= 1.5)")


def bench_evaluation(overrides: list[str]) -> dict:
    """What a training run spends on evaluating, without the training: the validations of a default run (the
    ``Validator`` of a fresh ``Trainer``, called ``episodes / eval_interval`` times) and its final test
    evaluation (``apps/train.py``'s: the human and IDM rows, the generalization report, the test rows of
    ``--run DIR``'s best.pt, a finished run's). The wall times, and the two together (issue 42's goal: <= 30 s)."""
    if "--run" not in overrides:
        raise SystemExit("bench evaluation: --run DIR (a finished training run, e.g. of python train.py data=ngsim)")
    i = overrides.index("--run")
    run, overrides = Path(overrides[i + 1]), overrides[:i] + overrides[i + 2 :]
    cfg = _cfg("config", ["logger=none", *overrides])
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    sp = build_splits(cfg.data)
    n = max(1, cfg.episodes // cfg.eval_interval)
    with tempfile.TemporaryDirectory() as tmp:
        validator = Trainer(cfg, sp, tmp).validator
        t0 = time.perf_counter()
        for _ in range(n):
            validator()
        t_val = time.perf_counter() - t0
    t0 = time.perf_counter()
    driven = baseline_trajectories(cfg, sp.test, FINAL_BASELINES)
    if cfg.generalization:
        member_generalization(cfg, [selected(run)], [cfg.reward], f"{cfg.data.source} test", sp.test)
    compare_models(cfg, sp, sp.test, FINAL_BASELINES, selected(run), driven=driven)
    t_final = time.perf_counter() - t0
    print(f"data: {sp.data}; torch threads {torch.get_num_threads()}; best.pt of {run}")
    print(f"validation ({n} calls): {t_val:.1f} s; final test evaluation: {t_final:.1f} s")
    print(f"validation and final test evaluation: {t_val + t_final:.1f} s (goal <= 30 s)")
    return {"validation_s": t_val, "final_evaluation_s": t_final}


POPULATION_WEIGHTS = (0.0, 0.5, 1.0, 2.0, 4.0)  # sweeps/reward_ablation.yaml's reward.w_fuel (x seeds 0, 1, 2)


def bench_population(overrides: list[str]) -> dict:
    """A population of 15 (sweeps/reward_ablation.yaml's settings: w_fuel 0, 0.5, 1, 2, 4 x seeds 0-2) against
    one of its members alone (seed 0, w_fuel 1), on the same reduced budget (``episodes=300
    eval_interval=100`` unless given), in this run, with the same threads: the wall time of training
    (collection, updates, validation, checkpoints; not the start-up, the first update, which compiles the
    update, or the final test evaluation: each run pays those once, whatever its budget). Last line: ``sweep throughput vs separate runs: <P x wall alone / wall of the
    population>``. ``--members P``: another population size (its members cycle through those settings).
    Before it, the members' generalization reports (``generalization_suite.n_per_family=50`` unless given)
    made in one batch against one member's alone: ``generalization reports vs one after another: <P x
    wall of one alone / wall of the P together>``."""
    from ..rl.trainer import Member  # lazy: only this benchmark builds members

    P = 15
    if "--members" in overrides:
        i = overrides.index("--members")
        P = int(overrides[i + 1])
        overrides = overrides[:i] + overrides[i + 2 :]
    given = {o.split("=")[0] for o in overrides}
    budget = [
        o
        for o in ("episodes=300", "eval_interval=100", "generalization_suite.n_per_family=50")
        if o.split("=")[0] not in given
    ]
    cfg = _cfg("config", ["logger=none", "logger.progress=false", *budget, *overrides])
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    sp = build_splits(cfg.data)
    print(
        f"data: {sp.data}; torch threads {torch.get_num_threads()}; {cfg.episodes} episodes per member, "
        f"validation every {cfg.eval_interval}; agent {cfg.agent.algo}, compile={cfg.agent.compile}"
    )
    walls, rows = {}, {}
    for n in (1, P):
        with tempfile.TemporaryDirectory() as tmp:
            members = []
            for p in range(n):
                w = POPULATION_WEIGHTS[p % len(POPULATION_WEIGHTS)] if n > 1 else 1.0
                seed = p // len(POPULATION_WEIGHTS) if n > 1 else 0
                d = Path(tmp) / str(p)
                d.mkdir()
                members.append(Member(seed, dataclasses.replace(cfg.reward, w_fuel=w), d, {"seed": seed}))
            t0 = time.perf_counter()
            tr = Trainer(cfg, sp, tmp, members=members, curves=write_curves)  # (as train.py writes them)
            startup = time.perf_counter() - t0
            t0 = time.perf_counter()
            progress = tr.train(progress_bar=False)
            walls[n] = time.perf_counter() - t0 - tr.timing.get("first_update", 0.0)  # not torch.compile's first call
            rows[n] = {
                "startup_s": startup,
                "train_s": walls[n],
                **{k: round(v, 2) for k, v in tr.timing.items()},
                "updates": progress[0].updates,
                "frames": progress[0].frames,
            }
            rows[n]["update_ms"], rows[n]["matmul_ms"] = update_matmul_ms(tr, cfg.agent.warmup_frames)
            t0 = time.perf_counter()  # (one member: exactly evaluate.py's report)
            member_generalization(
                cfg,
                [selected(m.run_dir) for m in members],
                [m.reward for m in members],
                f"{cfg.data.source} test",
                sp.test,
            )
            rows[n]["generalization_s"] = time.perf_counter() - t0
        print(
            f"P = {n:3d}: start-up {startup:5.1f} s, first update {tr.timing.get('first_update', 0):.1f} s, "
            f"training {walls[n]:7.1f} s ("
            + ", ".join(f"{k} {tr.timing[k]:.1f} s" for k in ("collect", "update", "validate", "checkpoint"))
            + f"), {rows[n]['updates']:,} updates per member",
            flush=True,
        )
    ratio = P * walls[1] / walls[P]
    g1, gP = rows[1]["generalization_s"], rows[P]["generalization_s"]
    print(f"per member: {walls[P] / P:.1f} s in the population, {walls[1]:.1f} s alone")
    (u1, m1), (uP, mP) = ((rows[k]["update_ms"], rows[k]["matmul_ms"]) for k in (1, P))
    print(  # (threads share a matrix product; the population's is arithmetic, a lone member's mostly overhead)
        f"one update: a member alone {u1:.2f} ms ({m1:.2f} ms of it in matrix products), the {P} together "
        f"{uP:.2f} ms ({mP:.2f} ms); their matrix products alone bound the updates' throughput vs separate "
        f"runs at {P * u1 / mP:.2f} (measured: {P * u1 / uP:.2f})"
    )
    print(
        f"generalization reports ({cfg.generalization_suite.n_per_family} scenarios per family): one member "
        f"alone {g1:.1f} s, the {P} together {gP:.1f} s"
    )
    print(f"generalization reports vs one after another: {P * g1 / gP:.2f}")
    print(f"sweep throughput vs separate runs: {ratio:.2f}")
    return {
        "members": P,
        "walls": walls,
        "rows": rows,
        "ratio": ratio,
        "generalization_ratio": P * g1 / gP,
        "matmul_bound": P * u1 / mP,
    }


PEER_COLUMNS = (  # (metrics.json key, column, digits)
    ("fuel_saving_vs_human_pct", "saving %", 2),
    ("fuel_per_km_saving_vs_human_pct", "per km %", 2),
    ("distance_gap_vs_human_pct", "distance %", 2),
    ("collisions", "collisions", 0),
    ("stalled_events", "stalls", 0),
    ("emergency_brake_steps", "emergency steps", 0),
)


def bench_peers(overrides: list[str]) -> dict:
    """The project's learner (``python train.py <overrides>``, as a user runs it) against Stable-Baselines3's
    TD3 and SAC (``rl/peers.py``) on the same training events, frame budget and update-to-data ratio, one
    after another on this machine (SB3 for as many frames as the project's run took); every policy evaluated by the package's rollout on the test events behind
    the safety filter (``compare_models``, as train.py's final evaluation). Wall: training alone (the
    project's without its final evaluation; SB3's ``learn``)."""
    from ..apps.evaluate import baseline_trajectories, compare_models  # lazy: only this benchmark evaluates policies
    from ..rl.peers import PEERS, train_peer  # lazy: needs the peers extra

    cfg = _cfg("config", ["logger=none", *overrides])
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    sp = build_splits(cfg.data)
    rows = {}
    print(f"data: {sp.data}, {len(sp.train)} training events, {len(sp.test)} test events; seed {cfg.seed}")
    with tempfile.TemporaryDirectory() as tmp:
        _, tm, met = run_train(overrides, sp.data, Path(tmp) / "eco", label="eco_torchrl")
        info = met["training"]
        rows[f"eco_torchrl {cfg.agent.algo}"] = {
            **met["models"]["ecofollower"],
            "wall_s": sum(tm.get(k, 0.0) for k in WALL_PARTS),
            "frames": info["frames"],
            "updates": info["updates"],
        }
        for name in ("human", "idm"):
            rows[name] = met["models"][name]
        human = baseline_trajectories(cfg, sp.test, ["human"])  # (driven once: every peer's row compares with it)
        for peer in PEERS:
            out = Path(tmp) / peer
            got = train_peer(cfg, sp, peer, out, frames=info["frames"])  # (the frames the project's run took)
            res = compare_models(cfg, sp, sp.test, ["human"], checkpoint=str(out / "policy.json"), driven=human)
            rows[f"sb3 {peer}"] = {**res["models"]["ecofollower"], **got}
    print()
    print("| model | " + " | ".join(c for _, c, _ in PEER_COLUMNS) + " | training wall s | frames | updates |")
    print("|---" * (len(PEER_COLUMNS) + 4) + "|")
    for name, r in rows.items():
        cells = [f"{r[k]:.{d}f}" if isinstance(r.get(k), float) else str(r.get(k, "-")) for k, _, d in PEER_COLUMNS]
        cells += [f"{r['wall_s']:.1f}", f"{r['frames']:,}", f"{r['updates']:,}"] if "wall_s" in r else ["-"] * 3
        print(f"| {name} | " + " | ".join(cells) + " |")
    return rows


def bench_oracle(overrides: list[str]) -> dict:
    """Solve time of the oracle on the test split (or its first N events): IPOPT with oracle.n_jobs
    processes, and the batched torch solver, with the torch solver's fuel relative to IPOPT's."""
    n = None
    if "--events" in overrides:
        i = overrides.index("--events")
        n, overrides = int(overrides[i + 1]), overrides[:i] + overrides[i + 2 :]
    cfg = _cfg("oracle", overrides)
    torch.set_num_threads(int(cfg.threads) or 1)
    es = build_splits(cfg.data).test
    es = es.subset(range(min(n, len(es)))) if n else es
    p = cfg.oracle
    rules = Rules.from_cfg(cfg.env, cfg.safety, p)
    print(f"data: {es.source}, {len(es)} test events, {es.n_steps} steps")
    out = {}
    fuel = {}
    for solver, jobs in (("ipopt", p.n_jobs), ("torch", 1)):
        r = solve(es, rules, solver, jobs, None, log=None)
        fuel[solver] = event_fuel_ml(replay(es, r["accel"], cfg.env), rules)
        out[f"{solver}_s"] = r["solve_s"]
        print(
            f"{solver:5s}: {r['solve_s']:8.1f} s ({jobs} process{'es' if jobs > 1 else ''}), "
            f"converged/feasible {int(r['converged'].sum())}/{len(es)}, fuel {float(fuel[solver].sum()) / 1000:.4f} L"
        )
    d = 100 * (fuel["torch"] / fuel["ipopt"] - 1)
    print(
        f"torch fuel vs IPOPT: {float(d.mean()):+.2f} % mean per event (min {float(d.min()):+.2f}, max "
        f"{float(d.max()):+.2f}); torch / IPOPT time {out['torch_s'] / out['ipopt_s']:.2f}x"
    )
    return out


def bench_mpc(overrides: list[str]) -> dict:
    """Wall time per env step of the MPC (``mpc=eco`` for the eco variant) on the test split, all
    events in one batch: the block-diagonal OSQP problem, against the same QP solved event by event
    (one OSQP problem per event, updated, warm-started and solved in a loop) on the same states."""
    cfg = _cfg("evaluate", [*overrides])
    es = build_splits(cfg.data).test
    p = cfg.mpc
    env = eval_env(es, cfg.env, cfg.reward)
    B = env.batch_size[0]
    pol = mpc_policy(p, cfg.env)
    n_steps, states = 100, []
    td = env.reset()
    pol(td.clone())  # set-up (sparse matrices, OSQP factorisation) not timed
    pol.mpc.stats.update(steps=0, iterations=0, solve_s=0.0)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        states.append(td["state"].double().numpy().copy())
        td = pol(td)
        _, td = env.step_and_maybe_reset(td)
    batched = (time.perf_counter() - t0) / n_steps
    st = pol.mpc.stats
    # one OSQP problem per event, each warm-started from its own event's previous step
    ones = [BatchedMPC(p, float(cfg.env.a_min), float(cfg.env.a_max), float(cfg.env.dt)) for _ in range(B)]
    for i, one in enumerate(ones):  # set-up not timed
        one.solve(states[0][i : i + 1, 0], states[0][i : i + 1, 1], states[0][i : i + 1, 2])
    k = 10
    t0 = time.perf_counter()
    for s in states[1 : k + 1]:
        for i, one in enumerate(ones):
            one.solve(s[i : i + 1, 0], s[i : i + 1, 1], s[i : i + 1, 2])
    loop = (time.perf_counter() - t0) / k
    print(f"data: {es.source}, {len(es)} test events in one batch (B = {B}); {p.name}, horizon {p.horizon}")
    print(
        f"batched block-diagonal OSQP: {batched * 1e3:.1f} ms per env step over {n_steps} steps "
        f"(OSQP {st['solve_s'] / n_steps * 1e3:.1f} ms, {st['iterations'] / n_steps:.0f} iterations per step)"
    )
    print(
        f"per-event OSQP loop:         {loop * 1e3:.1f} ms per env step over steps 1-{k} "
        f"({loop / B * 1e6:.0f} us per event)"
    )
    print(f"batched vs per-event loop: {loop / batched:.1f}x")
    return {"mpc_step_s": batched, "mpc_loop_step_s": loop}


@tool
def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    table = {
        "idm": bench_idm,
        "env": bench_env,
        "train": bench_train,
        "mpc": bench_mpc,
        "oracle": bench_oracle,
        "population": bench_population,
        "peers": bench_peers,
        "evaluation": bench_evaluation,
    }
    got = subcommand(argv, __doc__, (*table, "all"), "benchmark")
    if isinstance(got, int):
        return got
    what, rest = got
    torch.set_flush_denormal(True)
    for k in (
        [k for k in table if k not in ("oracle", "population", "peers", "evaluation")] if what == "all" else [what]
    ):  # minutes each
        if what == "all":
            print(f"=== bench {k}")
        table[k](rest)
    return 0
