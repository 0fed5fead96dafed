"""Benchmarks (wall times and ratios measured in one run; never timed unit tests).

    python -m eco_torchrl.bench idm   [hydra overrides]   IDM simulation + all metrics on the test split
    python -m eco_torchrl.bench env   [hydra overrides]   env vehicle-steps/s vs a per-event Python loop
    python -m eco_torchrl.bench train [hydra overrides]   DDPG updates/s and frames/s, projected training time
    python -m eco_torchrl.bench oracle [--events N] [hydra overrides]   oracle solve time: IPOPT (oracle.n_jobs) and torch
    python -m eco_torchrl.bench mpc   [hydra overrides]   MPC time per env step: one batched QP vs a per-event loop
    python -m eco_torchrl.bench all     (idm, env, train, mpc; the oracle bench takes minutes, run it on its own)

Defaults to data=ngsim when the real data is found, else the synthetic events.
"""

from __future__ import annotations

import math
import os
import sys
import time

import numpy as np
import torch


def _cfg(name: str, overrides: list[str]):
    from .config import compose, validate
    from .data.loaders import ENV_VAR

    if not any(o.startswith("data=") for o in overrides):
        d = os.environ.get(ENV_VAR) or "../shared/data/ngsim"
        if os.path.isfile(os.path.join(d, "zhu2020_testSet.mat")):
            overrides = ["data=ngsim", *overrides]
    cfg = compose(name, overrides)
    validate(cfg)  # a bad value: ConfigError, one line from main
    return cfg


def bench_idm(overrides: list[str]) -> dict:
    from .data import build_splits
    from .evaluation import idm_trajectories, metrics_of
    from .physics import IDMParams

    cfg = _cfg("evaluate", overrides)
    es = build_splits(cfg.data).test
    p = IDMParams(**cfg.idm)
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
        from .physics.fuel import A_MAX, A_MIN, VT_MICRO_NEG, VT_MICRO_POS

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
        f_h = (math.exp(-((math.log(h) - p.headway_mu) ** 2) / (2 * p.headway_sigma**2))
               / (h * p.headway_sigma * math.sqrt(2 * math.pi))) if 0 < h <= p.headway_max else -1.0
        jerk = (a - self.a_prev) / dt
        collision = gap < 0
        r = (p.w_ttc * f_ttc + p.w_headway * f_h - p.w_fuel * fuel / p.fuel_scale
             - p.w_jerk * jerk * jerk / p.jerk_scale - p.collision_penalty * collision)
        self.v, self.gap, self.rel, self.a_prev, self.t = v, gap, rel, a, self.t + 1
        done = collision or self.t >= len(self.ev) - 1
        return np.array([v, gap, rel]), r, done


def bench_env(overrides: list[str]) -> dict:
    from .data import build_splits
    from .env import CarFollowingEnv, RewardParams

    cfg = _cfg("evaluate", overrides)
    es = build_splits(cfg.data).train
    rp = RewardParams.from_cfg(cfg.reward)
    print(f"data: {es.source} (train split, {len(es)} events); torch threads {torch.get_num_threads()}")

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

    # (b) the batched env through TorchRL's step API (step_and_maybe_reset) and env.rollout
    for B, comp in ((1, False), (64, False), (1024, False), (8192, False), (65536, False), (65536, True)):
        kw = {"compile": {"warmup": 3}} if comp else {}
        env = CarFollowingEnv(es, cfg.reward, cfg.env, batch_size=B, mode="train", seed=0, **kw)
        steps = max(20, min(2000, int(2e6 // B)))
        actions = torch.rand(steps, B, 1) * 4 - 2
        td = env.reset()
        t_warm = time.perf_counter()
        for i in range(12 if comp else 5):  # compiling (and its recompiles) happen here
            td["action"] = actions[i % steps]
            _, td = env.step_and_maybe_reset(td)
        if comp:
            print(f"  (torch.compile of step_and_maybe_reset at B={B}: {time.perf_counter() - t_warm:.1f} s, not timed)")
        t0 = time.perf_counter()
        for i in range(steps):
            td["action"] = actions[i]
            _, td = env.step_and_maybe_reset(td)
        step_rate = steps * B / (time.perf_counter() - t0)
        roll_rate = float("nan")
        if not comp:  # env.rollout does not go through the compiled step_and_maybe_reset
            rsteps = max(10, steps // 4)
            t0 = time.perf_counter()
            env.rollout(rsteps, break_when_any_done=False)  # random actions from the action spec
            roll_rate = rsteps * B / (time.perf_counter() - t0)
        rows.append(("CarFollowingEnv" + (" +compile" if comp else ""), B, step_rate, roll_rate))
    print(f"{'implementation':24s} {'B':>6s} {'step API veh-steps/s':>22s} {'rollout veh-steps/s':>20s} {'speedup':>8s}")
    for name, B, r1, r2 in rows:
        r2s = f"{r2:20,.0f}" if r2 == r2 else f"{'-':>20s}"
        print(f"{name:24s} {B:6d} {r1:22,.0f} {r2s} {r1 / ref_rate:7.1f}x")
    best = max(rows[1:], key=lambda r: r[2])
    ratio = best[2] / ref_rate
    print(f"env speedup vs per-event loop: {ratio:.1f}x")
    return {"env_speedup": ratio, "best_B": best[1]}


def bench_train(overrides: list[str]) -> dict:
    """DDPG update cost vs batch size and width, collector frames/s, and the projected wall time of
    the configured training budget (episodes x mean event length frames, updates_per_batch per batch)."""
    from .data import build_splits
    from torchrl.collectors import Collector

    from .training import REPLAY_KEYS, Trainer

    cfg = _cfg("config", ["logger=none", *overrides])
    sp = build_splits(cfg.data)
    import tempfile

    print(f"data: {sp.data}; torch threads {torch.get_num_threads()}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for width in (64, 256):
            for bs in (128, 256, 512):
                c = _cfg("config", ["logger=none", f"agent.actor_hidden=[{width},{width}]",
                                    f"agent.critic_hidden=[{width},{width}]", f"agent.batch_size={bs}", *overrides])
                tr = Trainer(c, sp, tmp)
                col = Collector(tr.env, tr.policy, frames_per_batch=c.agent.frames_per_batch, total_frames=-1)
                it = iter(col)
                for _ in range(4):
                    tr.buffer.extend(next(it).reshape(-1).select(*REPLAY_KEYS))
                t0 = time.perf_counter()
                nb = 20
                for _ in range(nb):
                    next(it)
                fps = nb * c.agent.frames_per_batch / (time.perf_counter() - t0)
                col.shutdown()
                for _ in range(10):
                    tr._update()
                n = 100
                t0 = time.perf_counter()
                for _ in range(n):
                    tr._update()
                ups = n / (time.perf_counter() - t0)
                rows.append((width, bs, ups, fps))
    mean_len = float(sp.train.length.float().mean()) - 1
    frames = cfg.episodes * mean_len
    upd = frames / cfg.agent.frames_per_batch * cfg.agent.updates_per_batch
    print(f"budget: {cfg.episodes} episodes x {mean_len:.0f} frames = {frames:,.0f} frames, "
          f"{upd:,.0f} updates (updates_per_batch={cfg.agent.updates_per_batch} per {cfg.agent.frames_per_batch} frames)")
    print(f"{'width':>5s} {'batch':>5s} {'updates/s':>10s} {'collect frames/s':>17s} {'projected train s':>18s}")
    for w, bs, ups, fps in rows:
        print(f"{w:5d} {bs:5d} {ups:10.0f} {fps:17,.0f} {frames / fps + upd / ups:18.0f}")
    return {"rows": rows}


def bench_oracle(overrides: list[str]) -> dict:
    """Solve time of the oracle on the test split (or its first N events): IPOPT with oracle.n_jobs
    processes, and the batched torch solver, with the torch solver's fuel relative to IPOPT's."""
    from .data import build_splits
    from .oracle.problem import OracleParams, Rules
    from .oracle.run import event_fuel_ml, solve
    from .oracle.trajectories import replay

    n = None
    if "--events" in overrides:
        i = overrides.index("--events")
        n, overrides = int(overrides[i + 1]), overrides[:i] + overrides[i + 2:]
    cfg = _cfg("oracle", overrides)
    torch.set_num_threads(int(cfg.threads) or 1)
    es = build_splits(cfg.data).test
    es = es.subset(range(min(n, len(es)))) if n else es
    p = OracleParams.from_cfg(cfg.oracle)
    rules = Rules.from_cfg(cfg.env, cfg.safety, p)
    print(f"data: {es.source}, {len(es)} test events, {es.n_steps} steps")
    out = {}
    fuel = {}
    for solver, jobs in (("ipopt", p.n_jobs), ("torch", 1)):
        r = solve(es, rules, solver, jobs, None, log=None)
        fuel[solver] = event_fuel_ml(replay(es, r["accel"], cfg.env), rules)
        out[f"{solver}_s"] = r["solve_s"]
        print(f"{solver:5s}: {r['solve_s']:8.1f} s ({jobs} process{'es' if jobs > 1 else ''}), "
              f"converged/feasible {int(r['converged'].sum())}/{len(es)}, fuel {float(fuel[solver].sum()) / 1000:.4f} L")
    d = 100 * (fuel["torch"] / fuel["ipopt"] - 1)
    print(f"torch fuel vs IPOPT: {float(d.mean()):+.2f} % mean per event (min {float(d.min()):+.2f}, max "
          f"{float(d.max()):+.2f}); torch / IPOPT time {out['torch_s'] / out['ipopt_s']:.2f}x")
    return out
def bench_mpc(overrides: list[str]) -> dict:
    """Wall time per env step of the MPC (``mpc=eco`` for the eco variant) on the test split, all
    events in one batch: the block-diagonal OSQP problem, against the same QP solved event by event
    (one OSQP problem per event, updated, warm-started and solved in a loop) on the same states."""
    from .control.mpc import BatchedMPC, MPCParams, mpc_policy
    from .data import build_splits
    from .evaluation import eval_env

    cfg = _cfg("evaluate", [*overrides])
    es = build_splits(cfg.data).test
    p = MPCParams.from_cfg(cfg.mpc)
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
        one.solve(states[0][i:i + 1, 0], states[0][i:i + 1, 1], states[0][i:i + 1, 2])
    k = 10
    t0 = time.perf_counter()
    for s in states[1:k + 1]:
        for i, one in enumerate(ones):
            one.solve(s[i:i + 1, 0], s[i:i + 1, 1], s[i:i + 1, 2])
    loop = (time.perf_counter() - t0) / k
    print(f"data: {es.source}, {len(es)} test events in one batch (B = {B}); {p.name}, horizon {p.horizon}")
    print(f"batched block-diagonal OSQP: {batched * 1e3:.1f} ms per env step over {n_steps} steps "
          f"(OSQP {st['solve_s'] / n_steps * 1e3:.1f} ms, {st['iterations'] / n_steps:.0f} iterations per step)")
    print(f"per-event OSQP loop:         {loop * 1e3:.1f} ms per env step over steps 1-{k} "
          f"({loop / B * 1e6:.0f} us per event)")
    print(f"batched vs per-event loop: {loop / batched:.1f}x")
    return {"mpc_step_s": batched, "mpc_loop_step_s": loop}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv:
        print(__doc__)
        return 2
    what, rest = argv[0], argv[1:]
    from .config import ConfigError

    torch.set_flush_denormal(True)
    table = {"idm": bench_idm, "env": bench_env, "train": bench_train, "mpc": bench_mpc, "oracle": bench_oracle}
    if what != "all" and what not in table:
        print(f"unknown benchmark '{what}' (choose {', '.join(table)} or all)")
        return 2
    try:
        for k in [k for k in table if k != "oracle"] if what == "all" else [what]:  # oracle takes minutes
            if what == "all":
                print(f"=== bench {k}")
            table[k](rest)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
