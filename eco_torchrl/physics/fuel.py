"""VT-Micro fuel-consumption model (Ahn, Rakha, Trani & Van Aerde, 2002).

    F(v, a) = exp( sum_{i,j=0..3} K_ij v^i a^j )   [L/s]

with v in km/h, a in km/h/s, K = L for a >= 0 and K = M for a < 0 (rows are
powers of v, columns powers of a).  The cubic polynomial is only valid inside
the range of the data it was fitted on; outside it the cubic terms explode
(e.g. at a = -3 m/s^2 and 30 m/s the raw model gives 8.9 mL/s, more than at
cruise).  The acceleration is therefore clipped to [A_MIN, A_MAX] m/s^2 before
evaluating (defaults: -1.5 .. 3.0 m/s^2), and speed to [0, V_MAX].  Inside that range the
model is *not* monotone in a: it decreases below about -1.1 to -1.4 m/s^2 (by speed) and at the
switch a = 0 (``eco_torchrl.control.oracle.problem.non_monotone_region`` measures it).
"""

from __future__ import annotations

import torch

# Ahn et al. (2002) coefficients, rows: v^0..v^3, columns: a^0..a^3.
VT_MICRO_POS = (
    (-7.73452, 0.22946, -0.00561, 9.773e-05),
    (0.02799, 0.0068, -0.00077221, 8.38e-06),
    (-0.0002228, -4.402e-05, 7.90e-07, 8.17e-07),
    (1.09e-06, 4.80e-08, 3.27e-08, -7.79e-09),
)
VT_MICRO_NEG = (
    (-7.73452, -0.01799, -0.00427, 0.00018829),
    (0.02804, 0.00772, 0.00083744, -3.387e-05),
    (-0.00021988, -5.219e-05, -7.44e-06, 2.77e-07),
    (1.08e-06, 2.47e-07, 4.87e-08, 3.79e-10),
)
A_MIN = -1.5  # m/s^2
A_MAX = 3.0  # m/s^2
V_MAX = 40.0  # m/s
MS_TO_KMH = 3.6


def _poly(K, v: torch.Tensor, a: torch.Tensor, a2: torch.Tensor, a3: torch.Tensor) -> torch.Tensor:
    """sum_ij K_ij v^i a^j by Horner in v; in-place on fresh temporaries (this is the env's hottest
    function: ~3x faster than a [B,4] @ [4,8] matmul at B = 65k, see bench env)."""
    out = None
    for i in (3, 2, 1, 0):
        row = a3 * K[i][3]
        row.add_(a2, alpha=K[i][2]).add_(a, alpha=K[i][1]).add_(K[i][0])
        out = row if out is None else out.mul_(v).add_(row)
    return out


def vt_micro_fuel_rate(
    v: torch.Tensor,
    a: torch.Tensor,
    a_min: float = A_MIN,
    a_max: float = A_MAX,
    v_max: float = V_MAX,
) -> torch.Tensor:
    """Fuel rate in mL/s for speed ``v`` (m/s) and acceleration ``a`` (m/s^2), elementwise."""
    v = torch.as_tensor(v)
    if not v.is_floating_point():
        v = v.double()
    a = torch.as_tensor(a, dtype=v.dtype, device=v.device)
    v, a = torch.broadcast_tensors(v, a)
    a = a.clamp(a_min, a_max) * MS_TO_KMH
    v = v.clamp(0.0, v_max) * MS_TO_KMH
    a2 = a * a
    a3 = a2 * a
    expo = torch.where(a >= 0, _poly(VT_MICRO_POS, v, a, a2, a3), _poly(VT_MICRO_NEG, v, a, a2, a3))
    return torch.exp(expo).mul_(1000.0)
