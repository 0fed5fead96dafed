"""A deterministic synthetic car-following event set, the embedded default when no real data is configured.

Lead vehicles drive stop-and-go waves (two sinusoids plus an Ornstein-Uhlenbeck
perturbation around a base speed); human-like followers are IDM drivers with
per-driver parameters and noisy acceleration.  Positions are integrated so the
data convention of the NGSIM files holds: gap[t+1] = gap[t] + dt * rel[t+1].
Statistics are of the same order as NGSIM I-80 (speeds ~8 m/s, gaps ~12 m).
"""

from __future__ import annotations

import numpy as np

from .events import EventSet, from_arrays


def generate(n_events: int = 600, seed: int = 0, dt: float = 0.1, min_s: float = 15.0, max_s: float = 50.0) -> EventSet:
    if n_events < 1:
        raise ValueError(f"n_events must be >= 1, got {n_events}")
    rng = np.random.default_rng(seed)
    N = n_events
    L = rng.integers(int(min_s / dt) + 1, int(max_s / dt) + 1, size=N)
    T = int(L.max())
    t = np.arange(T) * dt
    base = rng.uniform(5.5, 11.0, N)[:, None]
    amp1 = rng.uniform(0.5, 3.0, N)[:, None]
    per1 = rng.uniform(15.0, 60.0, N)[:, None]
    amp2 = rng.uniform(0.2, 1.0, N)[:, None]
    per2 = rng.uniform(4.0, 12.0, N)[:, None]
    ph = rng.uniform(0, 2 * np.pi, (N, 2))
    ou = np.zeros((N, T))
    for k in range(1, T):
        ou[:, k] = ou[:, k - 1] * (1 - dt / 3.0) + 0.25 * np.sqrt(dt) * rng.standard_normal(N)
    v_lead = base + amp1 * np.sin(2 * np.pi * t / per1 + ph[:, :1]) + amp2 * np.sin(2 * np.pi * t / per2 + ph[:, 1:]) + ou
    v_lead = np.clip(v_lead, 0.5, None)

    # IDM drivers around the NGSIM-calibrated set
    v0 = rng.uniform(25, 35, N)
    Th = rng.uniform(0.9, 1.6, N)
    a_max = rng.uniform(0.8, 1.6, N)
    b = rng.uniform(1.0, 2.0, N)
    s0 = rng.uniform(1.5, 3.0, N)
    v = v_lead[:, 0] - rng.uniform(-1.0, 1.0, N)
    v = np.clip(v, 0.5, None)
    gap = s0 + v * Th * rng.uniform(0.8, 1.3, N)
    noise = np.zeros(N)
    out = np.empty((N, T, 4))
    for k in range(T):
        rel = v_lead[:, k] - v
        out[:, k] = np.stack([gap, v, rel, v_lead[:, k]], -1)
        if k == T - 1:
            break
        s_star = s0 + np.maximum(0.0, v * Th - v * rel / (2 * np.sqrt(a_max * b)))
        acc = a_max * (1 - (v / v0) ** 4 - (s_star / np.maximum(gap, 0.5)) ** 2)
        noise = noise * (1 - dt / 1.5) + 0.35 * np.sqrt(dt) * rng.standard_normal(N)
        acc = np.clip(acc + noise, -4.0, 2.5)
        v = np.maximum(v + acc * dt, 0.0)
        gap = gap + dt * (v_lead[:, k + 1] - v)
    arrays = [out[i, : L[i]] for i in range(N)]
    names = [f"synthetic[{i}]" for i in range(N)]
    return from_arrays(arrays, names, f"synthetic(n={N},seed={seed})", min_length=2)
