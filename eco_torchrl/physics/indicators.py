"""Safety, efficiency and comfort indicators and the reward terms of Zhu et al. (2020).

Conventions: ``gap`` bumper to bumper (m), ``v`` follower speed (m/s),
``rel`` = lead speed - follower speed (m/s, negative when closing in).
"""

from __future__ import annotations

import math

import torch

LOGNORMAL_MU = 0.4226
LOGNORMAL_SIGMA = 0.5436  # paper; Zhu et al. (2020) code uses 0.43659


def ttc(gap: torch.Tensor, rel: torch.Tensor) -> torch.Tensor:
    """Signed time-to-collision -gap/rel (s); +inf where rel == 0.

    Positive when the follower closes in (rel < 0), negative when it falls back.
    """
    safe = torch.where(rel == 0, torch.ones_like(rel), rel)
    return torch.where(rel == 0, torch.full_like(gap, math.inf), -gap / safe)


def time_headway(gap: torch.Tensor, v: torch.Tensor, v_eps: float = 1e-6) -> torch.Tensor:
    """Time headway gap / v (s), speed floored at ``v_eps``."""
    return gap / v.clamp_min(v_eps)


def jerk(a: torch.Tensor, a_prev: torch.Tensor, dt: float = 0.1) -> torch.Tensor:
    """Jerk (a_t - a_{t-1}) / dt (m/s^3)."""
    return (a - a_prev) / dt


def lognormal_pdf(x: torch.Tensor, mu: float, sigma: float) -> torch.Tensor:
    """Log-normal density; 0 for x <= 0."""
    xs = x.clamp_min(1e-12)
    z = (torch.log(xs) - mu) / sigma
    pdf = torch.exp(-0.5 * z * z) / (xs * sigma * math.sqrt(2 * math.pi))
    return torch.where(x > 0, pdf, torch.zeros_like(pdf))


def f_ttc(ttc_s: torch.Tensor, threshold: float = 4.0, eps: float = 1e-2) -> torch.Tensor:
    """ln(TTC / threshold) for 0 <= TTC <= threshold, else 0 (TTC floored at ``eps`` to stay finite)."""
    inside = (ttc_s >= 0) & (ttc_s <= threshold)
    val = torch.log(ttc_s.clamp(eps, threshold) / threshold)
    return torch.where(inside, val, torch.zeros_like(val))


def f_headway(
    h: torch.Tensor, mu: float = LOGNORMAL_MU, sigma: float = LOGNORMAL_SIGMA, h_max: float = math.inf
) -> torch.Tensor:
    """Log-normal pdf of the time headway; -1 when h <= 0 (paper) or h > ``h_max`` (an optional
    falling-behind penalty; the paper's pdf alone gives no reason to close a large gap)."""
    ok = (h > 0) & (h <= h_max)
    return torch.where(ok, lognormal_pdf(h, mu, sigma), torch.full_like(h, -1.0))


def f_jerk(jerk_ms3: torch.Tensor, scale: float = 3600.0) -> torch.Tensor:
    """-jerk^2 / scale (Zhu et al. 2020: scale 3600)."""
    return -(jerk_ms3 * jerk_ms3) / scale


def f_fuel(fuel_ml_s: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """-fuel_rate / scale (fuel rate in mL/s)."""
    return -fuel_ml_s / scale
