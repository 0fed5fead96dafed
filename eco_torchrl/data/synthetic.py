"""A deterministic synthetic car-following event set that looks like NGSIM I-80: the embedded default.

Leaders drive congested I-80-like waves: a stop-and-go wave of minutes (a sinusoid of
period ``wave_period`` and amplitude ``wave_amp`` around a per-run base speed) plus a
speed deviation driven by a fluctuating acceleration. That fluctuation is a damped
oscillator driven by white noise (period ``acc_period``, damping 0.5, standard deviation
``lead_acc_sd``): the recorded I-80 accelerations oscillate with a period of about 2.5 s
(their autocorrelation is 0.34 at 0.5 s and -0.1 at 1 s).

Followers are Human Driver Model drivers (Treiber, Kesting & Helbing 2006, "Delays,
inaccuracies and anticipation in microscopic traffic models", Physica A 360): an IDM
(``physics.idm.idm_acceleration``, per-driver parameters, desired time headway lognormal
around ``headway``) that sees
- the state of ``reaction_time`` ago, linearly interpolated between two steps,
- with temporal anticipation over the reaction time (gap' = gap + T_r rel, v' = v + T_r a),
- through Wiener-process estimation errors of correlation time 20 s: the gap is seen as
  gap * exp(``gap_error`` w_s), the relative speed with an error gap * ``rel_error`` * w_r
  (an inverse-TTC error),
plus the same kind of acceleration fluctuation as the leaders (``follower_acc_sd``).
Multi-anticipation is left out (one leader per event).

Events are cut out of 120 s runs (after a 30 s warm-up) the way the real ones were
extracted: windows in which the follower drives at >= 5 m/s with |rel| <= 2.5 m/s and a
positive gap throughout, longer than 15 s (15 s plus an exponential of mean
``extra_length_s``, at most 50 s). So the generator mimics the extraction filters of the
NGSIM events (see the data README) instead of producing speeds the real set cannot have.
Positions are integrated so that the data convention holds exactly:
gap[t+1] = gap[t] + dt * rel[t+1].

``SynthParams``' defaults were fitted to the real *training* events (data=ngsim, split
paper) by CMA-ES over the summed Kolmogorov-Smirnov distances of the step distributions
(``distributions``): see ``SynthParams`` for the command.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np
import torch

from ..physics.idm import idm_acceleration
from .events import EventSet, from_arrays

RUN_S = 120.0  # s simulated per run
WARMUP_S = 30.0  # s discarded at the start of each run
V_MIN, REL_MAX = 5.0, 2.5  # the extraction filters of the real events
ERR_TAU = 20.0  # s, correlation time of the estimation errors (Treiber et al. 2006)
ACC_DAMPING = 0.5


@dataclass(frozen=True)
class SynthParams:
    """Generator parameters. Defaults fitted on the real training events with
    ``python -m eco_torchrl.data fit-synthetic`` (see that command's docstring)."""

    # Fitted on the real training events (261, data=ngsim split=paper) by
    #   python -m eco_torchrl.data fit-synthetic --generations 25 --population 12 --runs 120
    # from the hand-set start HAND_START (summed KS 1.149 -> 0.432 against the real training events).
    lead_speed: float = 7.7216  # m/s, median of the per-run base speed
    lead_speed_sd: float = 0.124  # log-sd of the base speed across runs
    wave_amp: float = 0.8754  # m/s, mean stop-and-go wave amplitude
    wave_period: float = 214.249  # s, mean wave period
    lead_acc_sd: float = 1.0643  # m/s^2, leader acceleration fluctuation
    acc_period: float = 2.4049  # s, period of the acceleration fluctuation
    headway: float = 1.2086  # s, median desired time headway
    headway_sd: float = 0.5605  # log-sd of the desired time headway across drivers
    reaction_time: float = 0.2386  # s
    gap_error: float = 0.1661  # coefficient of variation of the gap estimate
    rel_error: float = 0.0214  # 1/s, inverse-TTC estimation error
    follower_acc_sd: float = 0.5677  # m/s^2
    extra_length_s: float = 8.5407  # s, mean event length beyond 15 s

    def vector(self) -> np.ndarray:
        return np.array([getattr(self, f.name) for f in fields(self)])


# where fit-synthetic starts (hand-set, of NGSIM's order; the fit reproduces from here)
HAND_START = SynthParams(
    lead_speed=8.5,
    lead_speed_sd=0.25,
    wave_amp=2.5,
    wave_period=120.0,
    lead_acc_sd=0.7,
    acc_period=2.5,
    headway=1.3,
    headway_sd=0.3,
    reaction_time=0.8,
    gap_error=0.05,
    rel_error=0.01,
    follower_acc_sd=0.5,
    extra_length_s=9.0,
)

# search box of fit-synthetic, per parameter
FIT_BOUNDS = {
    "lead_speed": (5.0, 14.0),
    "lead_speed_sd": (0.0, 0.6),
    "wave_amp": (0.0, 6.0),
    "wave_period": (30.0, 300.0),
    "lead_acc_sd": (0.05, 2.0),
    "acc_period": (1.0, 8.0),
    "headway": (0.5, 3.0),
    "headway_sd": (0.0, 0.8),
    "reaction_time": (0.0, 2.0),
    "gap_error": (0.0, 0.3),
    "rel_error": (0.0, 0.05),
    "follower_acc_sd": (0.0, 2.0),
    "extra_length_s": (2.0, 20.0),
}
NAMES = tuple(f.name for f in fields(SynthParams))


def _fluct(a, j, xi, sd, omega, dt):
    """One step of the damped oscillator a'' = -w^2 a - 2 z w a' + noise (stationary std ``sd``)."""
    q = sd**2 * 4 * ACC_DAMPING * omega**3
    j = j + dt * (-(omega**2) * a - 2 * ACC_DAMPING * omega * j) + torch.sqrt(q * dt) * xi
    return a + dt * j, j


@torch.no_grad()
def simulate_runs(theta: np.ndarray, rng: np.random.Generator, dt: float = 0.1) -> dict[str, np.ndarray]:
    """M runs of RUN_S seconds; ``theta`` [M, len(NAMES)] holds each run's generator parameters.
    Returns [M, R] arrays gap, v, rel, v_lead (the data convention) and ``extra`` [M]."""
    theta = np.array(theta, dtype=np.float64)  # a writable copy
    M = theta.shape[0]
    R = int(round(RUN_S / dt)) + 1
    P = {n: torch.as_tensor(theta[:, k], dtype=torch.float64) for k, n in enumerate(NAMES)}
    u = lambda lo, hi: torch.as_tensor(rng.uniform(lo, hi, M))  # noqa: E731
    g = lambda: torch.as_tensor(rng.standard_normal(M))  # noqa: E731
    noise = torch.as_tensor(rng.standard_normal((4, R, M)))
    # leaders
    base = P["lead_speed"] * torch.exp(P["lead_speed_sd"] * g())
    amp = P["wave_amp"] * u(0.5, 1.5)
    period = P["wave_period"] * u(0.6, 1.4)
    phase = u(0.0, 2 * np.pi)
    t = torch.arange(R, dtype=torch.float64)[:, None] * dt
    wave = base + amp * torch.sin(2 * np.pi * t / period + phase)  # [R, M]
    omega = 2 * np.pi / P["acc_period"]
    # drivers: IDM parameters [M, 6] (PARAM_NAMES order)
    Th = P["headway"] * torch.exp(P["headway_sd"] * g())
    idm = torch.stack([u(25.0, 35.0), Th, u(0.8, 1.6), u(1.0, 2.0), torch.full((M,), 4.0), u(1.5, 3.0)], -1)
    tr = P["reaction_time"] / dt  # reaction time in steps (interpolated)
    n_lag = torch.floor(tr).long()
    frac = tr - n_lag
    e = np.exp(-dt / ERR_TAU)
    VL = torch.empty(R, M, dtype=torch.float64)
    V, G, A = torch.empty_like(VL), torch.empty_like(VL), torch.zeros_like(VL)
    du, la, lj, fa, fj = (torch.zeros(M, dtype=torch.float64) for _ in range(5))
    ws, wr = g(), g()
    vl = wave[0].clamp_min(0.0)
    v = vl.clone()
    gap = idm[:, 5] + v * Th
    cols = torch.arange(M)
    for k in range(R):
        VL[k], V[k], G[k] = vl, v, gap
        if k == R - 1:
            break
        # the follower perceives the state of reaction_time ago, interpolated, and anticipates
        i0 = (k - n_lag).clamp_min(0)
        i1 = (k - n_lag - 1).clamp_min(0)

        def lagged(X, i0=i0, i1=i1):
            return (1 - frac) * X[i0, cols] + frac * X[i1, cols]

        v_d, g_d, a_d = lagged(V), lagged(G), lagged(A)
        rel_d = lagged(VL) - v_d
        s_p = (g_d + P["reaction_time"] * rel_d).clamp_min(0.1)
        v_p = (v_d + P["reaction_time"] * a_d).clamp_min(0.0)
        ws = e * ws + np.sqrt(1 - e * e) * noise[2, k]
        wr = e * wr + np.sqrt(1 - e * e) * noise[3, k]
        s_est = s_p * torch.exp(P["gap_error"] * ws)
        rel_est = rel_d + s_p * P["rel_error"] * wr
        fa, fj = _fluct(fa, fj, noise[1, k], P["follower_acc_sd"], omega, dt)
        acc = idm_acceleration(v_p, s_est, rel_est, idm).clamp(-8.0, 3.0) + fa
        A[k] = acc
        v = (v + acc * dt).clamp_min(0.0)
        # the leader
        la, lj = _fluct(la, lj, noise[0, k], P["lead_acc_sd"], omega, dt)
        du = du + dt * (la - du / 8.0)
        vl = (wave[k + 1] + du).clamp_min(0.0)
        gap = gap + dt * (vl - v)
    out = {"gap": G.T.numpy(), "v": V.T.numpy(), "v_lead": VL.T.numpy()}
    out["rel"] = out["v_lead"] - out["v"]
    return out


def extract_windows(
    runs: dict[str, np.ndarray],
    extra_s: np.ndarray,
    rng: np.random.Generator,
    dt: float = 0.1,
    min_s: float = 15.0,
    max_s: float = 50.0,
) -> list[tuple[int, int, int]]:
    """(run, start, length) of one window per run that passes the extraction filters (runs with
    none are left out); the length is min_s + Exp(extra_s), at most max_s; the start is random
    among the valid ones after the warm-up."""
    M, R = runs["v"].shape
    ok = (runs["v"] >= V_MIN) & (np.abs(runs["rel"]) <= REL_MAX) & (runs["gap"] > 0)
    w0 = int(round(WARMUP_S / dt))
    L = np.minimum(
        int(min_s / dt) + 1 + np.floor(rng.exponential(1.0, M) * extra_s / dt).astype(int), int(max_s / dt) + 1
    )
    L = np.minimum(L, R - w0)
    bad = np.concatenate([np.zeros((M, 1), int), np.cumsum(~ok, axis=1)], axis=1)  # [M, R+1]
    starts = np.arange(w0, R)[None, :]
    end = np.minimum(starts + L[:, None], R)
    valid = (bad[np.arange(M)[:, None], end] - bad[:, w0:R] == 0) & (starts + L[:, None] <= R)
    count = valid.sum(1)
    pick = np.floor(rng.random(M) * np.maximum(count, 1)).astype(int)
    out = []
    for i in np.nonzero(count > 0)[0]:
        s = int(np.nonzero(valid[i])[0][pick[i]]) + w0
        out.append((int(i), s, int(L[i])))
    return out


def window_arrays(runs, windows) -> list[np.ndarray]:
    return [np.stack([runs[c][i, s : s + L] for c in ("gap", "v", "rel", "v_lead")], -1) for i, s, L in windows]


def generate(
    n_events: int = 600,
    seed: int = 0,
    dt: float = 0.1,
    min_s: float = 15.0,
    max_s: float = 50.0,
    params: SynthParams | None = None,
) -> EventSet:
    """``n_events`` deterministic events (same ``seed``, same events), cut out of HDM runs."""
    if n_events < 1:
        raise ValueError(f"n_events must be >= 1, got {n_events}")
    p = params or SynthParams()
    rng = np.random.default_rng(seed)
    arrays: list[np.ndarray] = []
    for _ in range(50):
        M = max(32, int(1.3 * (n_events - len(arrays))) + 8)
        theta = np.broadcast_to(p.vector(), (M, len(NAMES)))
        runs = simulate_runs(theta, rng, dt)
        arrays += window_arrays(
            runs, extract_windows(runs, theta[:, NAMES.index("extra_length_s")], rng, dt, min_s, max_s)
        )
        if len(arrays) >= n_events:
            break
    else:
        raise ValueError(f"the synthetic generator found no {n_events} events passing the filters with {p}")
    arrays = arrays[:n_events]
    names = [f"synthetic[{i}]" for i in range(n_events)]
    return from_arrays(arrays, names, f"synthetic(n={n_events},seed={seed})", min_length=2)


# ------------------------------------------------------------------ distributions and distances
QUANTITIES = ("speed", "lead_speed", "gap", "headway", "rel_speed", "accel", "jerk")


def distributions(arrays: list[np.ndarray], dt: float = 0.1) -> dict[str, np.ndarray]:
    """Pooled step samples of events given as (T, 4) arrays: follower speed, lead speed, gap,
    time headway gap/v, relative speed (states); acceleration (v[t+1]-v[t])/dt (steps 0..L-2);
    jerk (a[t]-a[t-1])/dt (steps 1..L-2)."""
    out = {k: [] for k in QUANTITIES}
    for x in arrays:
        g, v, r, vl = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
        a = np.diff(v) / dt
        out["speed"].append(v), out["lead_speed"].append(vl), out["gap"].append(g), out["rel_speed"].append(r)
        out["headway"].append(g / np.maximum(v, 1e-6)), out["accel"].append(a), out["jerk"].append(np.diff(a) / dt)
    return {k: np.concatenate(v) for k, v in out.items()}


def distances(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Per quantity: two-sample Kolmogorov-Smirnov statistic and Wasserstein-1 distance (in the
    quantity's unit)."""
    from scipy.stats import ks_2samp, wasserstein_distance  # lazy: scipy.stats takes a second to import

    return {
        k: {"ks": float(ks_2samp(a[k], b[k]).statistic), "w1": float(wasserstein_distance(a[k], b[k]))}
        for k in QUANTITIES
    }


def fit(
    real_train: list[np.ndarray],
    generations: int = 30,
    population: int = 12,
    runs: int = 150,
    seed: int = 0,
    start: SynthParams | None = None,
    log=print,
) -> tuple[SynthParams, list[dict]]:
    """CMA-ES over ``SynthParams`` (within FIT_BOUNDS) minimising the summed KS statistics of
    ``distributions`` against ``real_train``, plus 0.5 x the share of runs that yield no event
    (keeps the generator efficient; fewer than 1 in 5 runs yielding an event scores the worst,
    len(QUANTITIES)). A generation simulates all candidates' runs as one batch with common
    random numbers (the same seed every generation)."""
    from cmaes import CMA  # optional: the calibrate/stress extra (cmaes)

    real = distributions(real_train)
    lo = np.array([FIT_BOUNDS[n][0] for n in NAMES])
    hi = np.array([FIT_BOUNDS[n][1] for n in NAMES])
    x0 = ((start or SynthParams()).vector() - lo) / (hi - lo)
    opt = CMA(
        mean=np.clip(x0, 0, 1),
        sigma=0.15,
        bounds=np.array([[0.0, 1.0]] * len(NAMES)),
        seed=seed,
        population_size=population,
    )

    def score(thetas: np.ndarray) -> np.ndarray:
        rng = np.random.default_rng(seed)  # common random numbers
        theta = np.repeat(thetas, runs, axis=0)
        R = simulate_runs(theta, rng)
        win = extract_windows(R, theta[:, NAMES.index("extra_length_s")], rng)
        out = np.full(len(thetas), float(len(QUANTITIES)))
        for c in range(len(thetas)):
            w = [x for x in win if x[0] // runs == c]
            if len(w) >= runs // 5:  # too few events pass the filters: worst score
                d = distances(distributions(window_arrays(R, w)), real)
                out[c] = sum(v["ks"] for v in d.values()) + 0.5 * (1 - len(w) / runs)
        return out

    best_x, best, history = x0, float(score(lo[None] + (hi - lo)[None] * np.clip(x0, 0, 1)[None])[0]), []
    log(f"[fit-synthetic] start: summed KS {best:.4f}")
    for gen in range(generations):
        us = np.stack([opt.ask() for _ in range(opt.population_size)])
        J = score(lo + (hi - lo) * us)
        opt.tell([(u_, float(j)) for u_, j in zip(us, J)])
        k = int(np.argmin(J))
        if J[k] < best:
            best, best_x = float(J[k]), us[k]
        history.append({"generation": gen + 1, "best": best, "mean": float(J.mean())})
        log(
            f"[fit-synthetic] generation {gen + 1}/{generations}: best {best:.4f}, population mean {float(J.mean()):.4f}"
        )
    theta = lo + (hi - lo) * best_x
    return SynthParams(**{n: float(round(v, 4)) for n, v in zip(NAMES, theta)}), history


def params_dict(p: SynthParams) -> dict[str, float]:
    return asdict(p)
