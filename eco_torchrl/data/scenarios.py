"""Seeded families of lead-vehicle profiles, built as ordinary (T, 4) events [gap, v, rel, v_lead].

Every family maps a parameter vector theta in [0, 1]^d (one row per scenario) to physical
parameters, then to a lead speed profile and lead jumps; random sampling draws theta uniformly,
the falsifier (``stress.falsify``) searches over it.  The lead stays within physical limits:
speed in [0, ``V_LEAD_MAX``] and acceleration in [env.a_emergency, ``A_LEAD_MAX``]; a cut-in or
cut-out replaces the leader, so the lead speed may step there (a different vehicle).

Only row 0's follower state and the lead columns matter to the env (``CarFollowingEnv``).  The
follower columns of rows >= 1 are those of a ghost that drives at the lead's speed (rel = 0), so
the gap column is gap[t] = gap[t-1] + jump[t] and ``data.events.lead_jumps`` recovers exactly the
jumps built here (each at least ``MIN_JUMP`` in size, above ``LEAD_JUMP_MIN``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..params import STRESS_FAMILIES
from .events import LEAD_JUMP_MIN, EventSet, from_arrays

V_LEAD_MAX = 35.0  # m/s: the speed range, 0-35 m/s (126 km/h)
A_LEAD_MAX = 3.0  # m/s^2: the bound on the lead's acceleration
MIN_JUMP = LEAD_JUMP_MIN + 0.5  # m: the smallest cut-in/cut-out, so that the env sees every one


@dataclass(frozen=True)
class Param:
    name: str
    lo: float
    hi: float
    log: bool = False

    def map(self, u: np.ndarray) -> np.ndarray:
        u = np.clip(u, 0.0, 1.0)
        if self.log:
            return np.exp(np.log(self.lo) + u * (np.log(self.hi) - np.log(self.lo)))
        return self.lo + u * (self.hi - self.lo)


@dataclass(frozen=True)
class Family:
    name: str
    doc: str
    duration_s: float
    params: tuple[Param, ...]
    build: Callable  # (P: dict name -> [n] array, n, T, ctx) -> (v_lead [n,T], jump [n,T], v0 [n], gap0 [n])

    @property
    def dim(self) -> int:
        return len(self.params)


@dataclass
class Ctx:
    dt: float
    a_lo: float  # the lead's hardest braking (env.a_emergency, < 0)
    rng: np.random.Generator


# ------------------------------------------------------------------ the lead-speed integrator
def lead_speed(
    v_start, seg_end, targets, up, down, T: int, ctx: Ctx, noise_std=None, reset_step=None, reset_v=None
) -> np.ndarray:
    """[n, T] lead speeds.  Segment k (steps up to ``seg_end[:, k]``) drives toward ``targets[:, k]``
    at most at ``up[:, k]`` / ``down[:, k]`` m/s^2, plus white acceleration noise of std
    ``noise_std`` [n]; acceleration clipped to [ctx.a_lo, A_LEAD_MAX], speed to [0, V_LEAD_MAX].
    ``reset_step``/``reset_v`` [n]: the speed is set to ``reset_v`` at that step (a new leader)."""
    n, K = targets.shape
    rows = np.arange(n)
    v = np.clip(np.asarray(v_start, dtype=np.float64), 0.0, V_LEAD_MAX)
    out = np.empty((n, T))
    out[:, 0] = v
    k = np.zeros(n, dtype=np.int64)
    eps = ctx.rng.standard_normal((n, T)) if noise_std is not None else None
    for t in range(1, T):
        k = np.minimum(k + (t >= seg_end[rows, k]), K - 1)
        a = np.clip((targets[rows, k] - v) / ctx.dt, -down[rows, k], up[rows, k])
        if eps is not None:
            a = a + noise_std * eps[:, t]
        a = np.clip(a, ctx.a_lo, A_LEAD_MAX)
        v = np.clip(v + a * ctx.dt, 0.0, V_LEAD_MAX)
        if reset_step is not None:
            v = np.where(t == reset_step, reset_v, v)
        out[:, t] = v
    return out


def _ends(durations_s: np.ndarray, dt: float) -> np.ndarray:
    """Segment end steps from durations (s), each segment at least one step."""
    return np.cumsum(np.maximum(np.round(durations_s / dt), 1.0), axis=1).astype(np.int64)


def _follower(P, vl0):
    """Initial follower state from the common parameters: speed offset and time headway."""
    v0 = np.clip(vl0 + P["dv0"], 0.0, V_LEAD_MAX)
    return v0, P["g_extra"] + P["h0"] * v0


FOLLOWER = (Param("dv0", -2.0, 2.0), Param("h0", 0.8, 3.0), Param("g_extra", 1.0, 5.0))
# cut-ins: the jump is relative to the ghost's gap, so start near the headways the models hold
# (IDM T = 1.05 s, the RL policy ~1.4 s): the merging car then lands about gap_new ahead
FOLLOWER_CUT_IN = (Param("dv0", -2.0, 2.0), Param("h0", 0.8, 1.6), Param("g_extra", 1.0, 5.0))


def _const(x, n, K):
    return np.broadcast_to(np.asarray(x, dtype=np.float64).reshape(-1, 1), (n, K)).copy()


# ------------------------------------------------------------------ families
def _stop_and_go(P, n, T, ctx):
    W = 40  # waves (each a stop and a restart): more than 120 s can hold
    vh, dec, acc = P["v_high"], P["decel"], P["accel"]
    dur = np.empty((n, 1 + 2 * W))
    dur[:, 0] = P["t_first"]
    dur[:, 1::2] = (vh / dec + P["stop_s"])[:, None]
    dur[:, 2::2] = (vh / acc + P["cruise_s"])[:, None]
    tg = np.zeros((n, 1 + 2 * W))
    tg[:, 0::2] = vh[:, None]
    vl = lead_speed(vh, _ends(dur, ctx.dt), tg, _const(acc, n, 1 + 2 * W), _const(dec, n, 1 + 2 * W), T, ctx)
    v0, g0 = _follower(P, vl[:, 0])
    return vl, np.zeros((n, T)), v0, g0


def _hard_brake(P, n, T, ctx):
    dur = np.stack([P["t_brake"], np.full(n, 1e6)], 1)
    tg = np.stack([P["v"], np.zeros(n)], 1)
    dec = np.minimum(P["decel_frac"] * -ctx.a_lo, -ctx.a_lo)
    vl = lead_speed(P["v"], _ends(dur, ctx.dt), tg, _const(A_LEAD_MAX, n, 2), _const(dec, n, 2), T, ctx)
    v0, g0 = _follower(P, vl[:, 0])
    return vl, np.zeros((n, T)), v0, g0


def _jump_step(t_s, T, dt):
    return np.clip(np.round(t_s / dt).astype(np.int64), 1, T - 1)


def _cut_in(P, n, T, ctx):
    tc = _jump_step(P["t_cut"], T, ctx.dt)
    v_new = np.clip(P["v"] + P["dv_new"], 0.0, V_LEAD_MAX)
    # old leader cruises until the cut-in; the new one holds v_new, then brakes toward v_after
    t_cut = tc * ctx.dt
    dur = np.stack([t_cut, P["t_hold"], np.full(n, 1e6)], 1)
    tg = np.stack([P["v"], v_new, P["after_frac"] * v_new], 1)
    dec = np.stack([np.ones(n), np.ones(n), P["decel_after"]], 1)
    vl = lead_speed(P["v"], _ends(dur, ctx.dt), tg, _const(A_LEAD_MAX, n, 3), dec, T, ctx, reset_step=tc, reset_v=v_new)
    v0, g0 = _follower(P, vl[:, 0])
    jump = np.zeros((n, T))
    jump[np.arange(n), tc] = np.minimum(P["gap_new"] - g0, -MIN_JUMP)  # the ghost's gap drops to gap_new
    return vl, jump, v0, g0


def _cut_out(P, n, T, ctx):
    tc = _jump_step(P["t_cut"], T, ctx.dt)
    v_new = P["v_new_frac"] * P["v"]
    dur = np.stack([tc * ctx.dt, P["t_hold"], np.full(n, 1e6)], 1)
    tg = np.stack([P["v"], v_new, P["v"]], 1)  # the revealed car holds v_new, then drives off
    vl = lead_speed(
        P["v"],
        _ends(dur, ctx.dt),
        tg,
        _const(P["accel_after"], n, 3),
        _const(1.0, n, 3),
        T,
        ctx,
        reset_step=tc,
        reset_v=v_new,
    )
    v0, g0 = _follower(P, vl[:, 0])
    jump = np.zeros((n, T))
    jump[np.arange(n), tc] = np.maximum(P["jump"], MIN_JUMP)
    return vl, jump, v0, g0


K_RANGE = 6


def _speed_range(P, n, T, ctx):
    K = K_RANGE
    tg = np.stack([P[f"v{k}"] for k in range(K)], 1)
    up = np.stack([P[f"up{k}"] for k in range(K)], 1)
    dn = np.stack([P[f"down{k}"] for k in range(K)], 1)
    dur = np.stack([P[f"t{k}"] for k in range(K)], 1)
    dur[:, -1] = 1e6
    vl = lead_speed(P["v_start"], _ends(dur, ctx.dt), tg, up, dn, T, ctx)
    v0, g0 = _follower(P, vl[:, 0])
    return vl, np.zeros((n, T)), v0, g0


K_LONG = 20


def _long(P, n, T, ctx):
    K = K_LONG
    tg = np.stack([P[f"v{k}"] for k in range(K)], 1)
    dur = np.stack([P[f"t{k}"] for k in range(K)], 1)
    dur[:, -1] = 1e6
    vl = lead_speed(P["v_start"], _ends(dur, ctx.dt), tg, _const(P["up"], n, K), _const(P["down"], n, K), T, ctx)
    v0, g0 = _follower(P, vl[:, 0])
    return vl, np.zeros((n, T)), v0, g0


M_STEPS = 4


def _noise(P, n, T, ctx):
    M = M_STEPS
    times = np.sort(np.stack([P[f"t_step{m}"] for m in range(M)], 1), axis=1)
    steps = np.stack([P[f"dv_step{m}"] for m in range(M)], 1)
    tg = np.concatenate([P["v"][:, None], P["v"][:, None] + np.cumsum(steps, 1)], 1)
    tg = np.clip(tg, 0.0, V_LEAD_MAX)
    dur = np.diff(np.concatenate([np.zeros((n, 1)), times, np.full((n, 1), 1e6)], 1), axis=1)
    # the steps run at the physical limits
    vl = lead_speed(
        P["v"],
        _ends(dur, ctx.dt),
        tg,
        _const(A_LEAD_MAX, n, M + 1),
        _const(-ctx.a_lo, n, M + 1),
        T,
        ctx,
        noise_std=P["noise_std"],
    )
    v0, g0 = _follower(P, vl[:, 0])
    return vl, np.zeros((n, T)), v0, g0


def _initial_gap(P, n, T, ctx):
    vl0 = np.clip(P["v0"] + P["dv_lead"], 0.0, V_LEAD_MAX)
    dur = np.stack([P["t_cruise"], np.full(n, 1e6)], 1)
    tg = np.stack([vl0, P["end_frac"] * vl0], 1)
    vl = lead_speed(vl0, _ends(dur, ctx.dt), tg, _const(A_LEAD_MAX, n, 2), _const(P["decel"], n, 2), T, ctx)
    return vl, np.zeros((n, T)), P["v0"], P["gap0"]


def _pull_away(P, n, T, ctx):
    """The follower at or near rest, the leader pulls away to a cruise (a green light, a queue that
    dissolves, a leader that speeds off): nothing forces the follower to stay behind."""
    vl0 = P["v_lead0"]
    dur = np.stack([P["t_start"], np.full(n, 1e6)], 1)
    tg = np.stack([vl0, P["v_high"]], 1)
    vl = lead_speed(vl0, _ends(dur, ctx.dt), tg, np.stack([np.ones(n), P["up"]], 1), _const(1.0, n, 2), T, ctx)
    return vl, np.zeros((n, T)), P["v0"], P["gap0"]


FAMILIES: dict[str, Family] = {
    f.name: f
    for f in (
        Family(
            "stop_and_go",
            "stop-and-go waves with full stops (braking 0.3-3 m/s^2, stops up to 30 s)",
            120.0,
            (
                Param("v_high", 3.0, 20.0),
                Param("decel", 0.3, 3.0),
                Param("accel", 0.3, 2.5),
                Param("stop_s", 0.0, 30.0),
                Param("cruise_s", 2.0, 30.0),
                Param("t_first", 0.0, 20.0),
            )
            + FOLLOWER,
            _stop_and_go,
        ),
        Family(
            "hard_brake",
            "cruise at 5-35 m/s, then brake to a standstill at 2 m/s^2 up to the emergency bound",
            60.0,
            (Param("v", 5.0, V_LEAD_MAX), Param("t_brake", 1.0, 20.0), Param("decel_frac", 0.25, 1.0)) + FOLLOWER,
            _hard_brake,
        ),
        Family(
            "cut_in",
            "a car merges in front: the gap drops to 2-15 m, the new leader 5 m/s slower to 2 m/s faster,"
            " then may brake",
            60.0,
            (
                Param("v", 3.0, V_LEAD_MAX),
                Param("t_cut", 2.0, 30.0),
                Param("gap_new", 2.0, 15.0),
                Param("dv_new", -5.0, 2.0),
                Param("t_hold", 0.0, 10.0),
                Param("after_frac", 0.0, 1.0),
                Param("decel_after", 0.1, 4.0),
            )
            + FOLLOWER_CUT_IN,
            _cut_in,
        ),
        Family(
            "cut_out",
            "the leader leaves the lane: the gap jumps up 3-60 m to a slower or stopped car",
            60.0,
            (
                Param("v", 3.0, V_LEAD_MAX),
                Param("t_cut", 2.0, 30.0),
                Param("jump", 3.0, 60.0),
                Param("v_new_frac", 0.0, 1.0),
                Param("t_hold", 0.0, 20.0),
                Param("accel_after", 0.3, 2.5),
            )
            + FOLLOWER,
            _cut_out,
        ),
        Family(
            "speed_range",
            "six speed targets anywhere in 0-35 m/s (up to 3 m/s^2, down to the emergency bound)",
            120.0,
            (Param("v_start", 0.0, V_LEAD_MAX),)
            + tuple(Param(f"v{k}", 0.0, V_LEAD_MAX) for k in range(K_RANGE))
            + tuple(Param(f"t{k}", 3.0, 25.0) for k in range(K_RANGE))
            + tuple(Param(f"up{k}", 0.3, A_LEAD_MAX) for k in range(K_RANGE))
            + tuple(Param(f"down{k}", 0.3, 8.0) for k in range(K_RANGE))
            + FOLLOWER,
            _speed_range,
        ),
        Family(
            "long",
            "10-minute events: 20 speed targets in 0-30 m/s",
            600.0,
            (Param("v_start", 0.0, 30.0), Param("up", 0.3, 2.5), Param("down", 0.3, 4.0))
            + tuple(Param(f"v{k}", 0.0, 30.0) for k in range(K_LONG))
            + tuple(Param(f"t{k}", 10.0, 60.0) for k in range(K_LONG))
            + FOLLOWER,
            _long,
        ),
        Family(
            "noise",
            "cruise 2-30 m/s with four speed steps of -6..+4 m/s (at the limits) and white"
            " acceleration noise up to 2.5 m/s^2",
            60.0,
            (Param("v", 2.0, 30.0), Param("noise_std", 0.0, 2.5))
            + tuple(Param(f"t_step{m}", 0.0, 60.0) for m in range(M_STEPS))
            + tuple(Param(f"dv_step{m}", -6.0, 4.0) for m in range(M_STEPS))
            + FOLLOWER,
            _noise,
        ),
        Family(
            "initial_gap",
            "initial gaps of 0.5-150 m (log-uniform) at 0-30 m/s; the leader then slows",
            60.0,
            (
                Param("v0", 0.0, 30.0),
                Param("gap0", 0.5, 150.0, log=True),
                Param("dv_lead", -5.0, 5.0),
                Param("t_cruise", 0.0, 20.0),
                Param("end_frac", 0.0, 1.0),
                Param("decel", 0.5, 4.0),
            ),
            _initial_gap,
        ),
        Family(
            "pull_away",
            "the follower at 0-3 m/s, 3-100 m behind (log-uniform) a leader at 0-5 m/s that after"
            " 0-10 s pulls away at 0.3-3 m/s^2 to 5-30 m/s",
            60.0,
            (
                Param("v0", 0.0, 3.0),
                Param("gap0", 3.0, 100.0, log=True),
                Param("v_lead0", 0.0, 5.0),
                Param("t_start", 0.0, 10.0),
                Param("up", 0.3, A_LEAD_MAX),
                Param("v_high", 5.0, 30.0),
            ),
            _pull_away,
        ),
    )
}
# the names are declared once, in params.py (the config checks use them); every one is built here
if tuple(FAMILIES) != STRESS_FAMILIES:
    raise ImportError(f"params.STRESS_FAMILIES {STRESS_FAMILIES} must name the families built here: {tuple(FAMILIES)}")


def check_families(names) -> list[str]:
    names = list(names)
    bad = [n for n in names if n not in FAMILIES]
    if bad:
        raise ValueError(f"unknown famil{'ies' if len(bad) > 1 else 'y'} {bad} (choose from {list(FAMILIES)})")
    if not names:
        raise ValueError("no families given")
    return names


def build_arrays(fam: Family, theta: np.ndarray, dt: float, a_emergency: float, seed) -> list[np.ndarray]:
    """(T, 4) float64 events [gap, v, rel, v_lead] of ``fam`` at the parameters ``theta`` [n, d] in [0, 1]."""
    theta = np.atleast_2d(np.asarray(theta, dtype=np.float64))
    n = theta.shape[0]
    if theta.shape[1] != fam.dim:
        raise ValueError(f"{fam.name}: theta has {theta.shape[1]} columns, the family has {fam.dim} parameters")
    P = {p.name: p.map(theta[:, j]) for j, p in enumerate(fam.params)}
    T = int(round(fam.duration_s / dt)) + 1
    ctx = Ctx(dt=dt, a_lo=float(a_emergency), rng=np.random.default_rng(seed))
    vl, jump, v0, g0 = fam.build(P, n, T, ctx)
    gap = g0[:, None] + np.cumsum(jump, axis=1)  # the ghost follower: rel = 0 from step 1
    v = vl.copy()
    v[:, 0] = v0
    rel = np.zeros_like(vl)
    rel[:, 0] = vl[:, 0] - v0
    ev = np.stack([gap, v, rel, vl], axis=-1)
    return [ev[i] for i in range(n)]


def build_events(fam: Family, theta: np.ndarray, dt: float, a_emergency: float, seed, tag: str = "") -> EventSet:
    arrays = build_arrays(fam, theta, dt, a_emergency, seed)
    names = [f"stress:{fam.name}{tag}[{i}]" for i in range(len(arrays))]
    return from_arrays(arrays, names, f"stress:{fam.name}(seed={seed})")


def sample(fam: Family, n: int, seed) -> np.ndarray:
    """Uniform random parameters theta [n, d] (seeded)."""
    return np.random.default_rng(seed).random((n, fam.dim))


def scenario_set(
    families, n: int, seed: int, dt: float, a_emergency: float, max_s: float | None = None, tag: str = "stress"
) -> tuple[EventSet, list[str]]:
    """``n`` scenarios of each of ``families`` at ``seed`` (each family seeded ``[seed, family index]``, as
    the stress suite), each cut to ``max_s`` seconds (None: whole), as one event set named ``tag``; and
    the family of each event. The validation scenarios and a mixture's stress component."""
    steps = None if max_s is None else int(round(float(max_s) / dt)) + 1
    arrays, family = [], []
    for name in check_families(families):
        fam = FAMILIES[name]
        s = [int(seed), list(FAMILIES).index(name)]
        arrays += [a[:steps] for a in build_arrays(fam, sample(fam, int(n), s), dt, a_emergency, s + [1])]
        family += [name] * int(n)
    names = [f"{tag}:{f}[{i}]" for i, f in enumerate(family)]
    return from_arrays(arrays, names, f"{tag}(seed={int(seed)})"), family
