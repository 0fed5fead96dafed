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
    return (-gap / rel).masked_fill_(rel == 0, math.inf)


def time_headway(gap: torch.Tensor, v: torch.Tensor, v_eps: float = 1e-6) -> torch.Tensor:
    """Time headway gap / v (s), speed floored at ``v_eps``."""
    return gap / v.clamp_min(v_eps)


def jerk(a: torch.Tensor, a_prev: torch.Tensor, dt: float = 0.1) -> torch.Tensor:
    """Jerk (a_t - a_{t-1}) / dt (m/s^3)."""
    return (a - a_prev) / dt


def _lognormal_pdf_pos(x: torch.Tensor, mu: float, sigma: float) -> torch.Tensor:
    xs = x.clamp_min(1e-12)
    z = (torch.log(xs) - mu) / sigma
    return torch.exp(-0.5 * z * z) / (xs * sigma * math.sqrt(2 * math.pi))


def lognormal_pdf(x: torch.Tensor, mu: float, sigma: float) -> torch.Tensor:
    """Log-normal density; 0 for x <= 0."""
    return _lognormal_pdf_pos(x, mu, sigma).masked_fill_(~(x > 0), 0.0)


def f_ttc(ttc_s: torch.Tensor, threshold: float = 4.0, eps: float = 1e-2) -> torch.Tensor:
    """ln(TTC / threshold) for 0 <= TTC <= threshold, else 0 (TTC floored at ``eps`` to stay finite)."""
    outside = (ttc_s < 0) | (ttc_s > threshold) | ttc_s.isnan()
    return torch.log(ttc_s.clamp(eps, threshold) / threshold).masked_fill_(outside, 0.0)


def f_headway(
    h: torch.Tensor, mu: float = LOGNORMAL_MU, sigma: float = LOGNORMAL_SIGMA, h_max: float = math.inf
) -> torch.Tensor:
    """Log-normal pdf of the time headway; -1 when h <= 0 (paper) or h > ``h_max`` (an optional
    falling-behind penalty; the paper's pdf alone gives no reason to close a large gap)."""
    bad = ~((h > 0) & (h <= h_max))
    return _lognormal_pdf_pos(h, mu, sigma).masked_fill_(bad, -1.0)


def f_jerk(jerk_ms3: torch.Tensor, scale: float = 3600.0) -> torch.Tensor:
    """-jerk^2 / scale (Zhu et al. 2020: scale 3600)."""
    return -(jerk_ms3 * jerk_ms3) / scale


def f_fuel(fuel_ml_s: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """-fuel_rate / scale (fuel rate in mL/s)."""
    return -fuel_ml_s / scale


def f_far(gap: torch.Tensor, v: torch.Tensor, h_max: float, gap0: float = 10.0, scale: float = 50.0) -> torch.Tensor:
    """The catch-up term: -log(1 + excess / ``scale``), ``excess`` = the gap beyond what ``h_max``
    allows at the follower's speed, ``[gap - gap0 - h_max v]_+`` (m; ``gap0`` a standstill allowance, so
    a car queued behind a stopped leader pays nothing).  0 within the headway band; beyond it the
    penalty keeps growing with the distance to make up, so falling further behind always costs more
    and standing still while the leader drives away is never the cheapest state (the flat -1 of
    ``f_headway`` beyond ``h_max`` alone gives no reason to close a large gap).  Logarithmic, so it
    stays bounded in size (a 1 km excess at scale 50 m: -3.0) with a gradient everywhere."""
    if not math.isfinite(h_max):
        return torch.zeros_like(gap)
    excess = (gap - gap0 - h_max * v.clamp_min(0.0)).clamp_min(0.0)
    return -torch.log1p(excess / scale)


def f_brake(accel: torch.Tensor, bound: float = -2.0) -> torch.Tensor:
    """The comfort term on hard braking: -([bound - a]_+)^2, ``a`` the realised acceleration (m/s^2),
    ``bound`` the comfort bound (``env.a_min``, the policy's own lowest command): 0 for any braking the
    policy commands itself, and growing with the square of the braking the safety filter adds below it
    (-36 for a full -8 m/s^2 stop behind a -2 bound), so a policy pays for needing the filter."""
    return -((bound - accel).clamp_min(0.0) ** 2)
