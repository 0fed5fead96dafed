"""A convex fuel surrogate of VT-Micro for the eco MPC, fitted by least squares.

    F(v, a) ~ c0(v) + c1(v) a + c2(v) a+ + c3(v) a+^2          [mL/s],  a+ = max(a, 0)

with each c_i a polynomial in the speed v (m/s) of degree ``deg``.  For a fixed v it is convex in
a whenever c2(v) >= 0 and c3(v) >= 0 (a+ and a+^2 are convex, c1 a is linear); the fit checks
that on its speed grid.  VT-Micro has a kink at a = 0 (its two coefficient matrices) and is
nearly flat under braking, which a plain quadratic in a cannot follow: the a+ terms cut the
maximal error on the I-80 region from 0.74 to 0.35 mL/s (R^2 0.9966 to 0.9992) (``python -m eco_torchrl.control.fuel_surrogate``
prints both fits).  In the QP the a+ terms become an auxiliary variable p >= u, p >= 0 with cost
c2 p + c3 p^2 (the optimum sits at p = max(u, 0)).

The fit grid is the (v, a) region the controller can reach on I-80: v in [0, v_max] (the
training events' top speed is 21.2 m/s, the default v_max is 22) and a in the action bounds,
with VT-Micro evaluated as everywhere else (``physics.fuel``, acceleration clipped to the
env's fuel validity range).  Nothing is pasted: the coefficients are refitted (a few ms) each
time a controller is built.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..physics.fuel import A_MAX, A_MIN, vt_micro_fuel_rate


@dataclass
class FuelSurrogate:
    coef: np.ndarray  # [4, deg+1]: rows c0..c3, columns powers of v
    r2: float  # on the fit grid
    max_err: float  # mL/s, on the fit grid
    rmse: float
    v_max: float
    a_min: float
    a_max: float
    basis: str = "plus"

    def coeffs(self, v) -> np.ndarray:
        """[..., 4] coefficients (c0, c1, c2, c3) at speeds ``v``; a plain quadratic has c2 = 0."""
        v = np.asarray(v, dtype=np.float64)
        return np.stack([np.polynomial.polynomial.polyval(v, c) for c in self.coef], -1)

    def dc0_dv(self, v) -> np.ndarray:
        v = np.asarray(v, dtype=np.float64)
        return np.polynomial.polynomial.polyval(v, np.polynomial.polynomial.polyder(self.coef[0]))

    def __call__(self, v, a) -> np.ndarray:
        c = self.coeffs(v)
        a = np.asarray(a, dtype=np.float64)
        ap = np.maximum(a, 0.0)
        return c[..., 0] + c[..., 1] * a + c[..., 2] * ap + c[..., 3] * ap * ap

    def describe(self) -> str:
        return (
            f"fuel surrogate ({self.basis}) on v in [0, {self.v_max:g}] m/s, a in [{self.a_min:g}, {self.a_max:g}] "
            f"m/s^2: R^2 {self.r2:.5f}, max error {self.max_err:.3f} mL/s, RMSE {self.rmse:.3f} mL/s"
        )


def _features(V: np.ndarray, A: np.ndarray, deg: int, basis: str) -> np.ndarray:
    ap = np.maximum(A, 0.0)
    terms = [np.ones_like(A), A, ap, ap * ap] if basis == "plus" else [np.ones_like(A), A, np.zeros_like(A), A * A]
    return np.stack([V**i * t for t in terms for i in range(deg + 1)], -1)


def fit_fuel_surrogate(
    v_max: float = 22.0,
    a_min: float = -2.0,
    a_max: float = 2.0,
    deg: int = 3,
    fuel_a_min: float = A_MIN,
    fuel_a_max: float = A_MAX,
    basis: str = "plus",
    n_v: int = 89,
    n_a: int = 81,
) -> FuelSurrogate:
    """Least-squares fit on a uniform (v, a) grid; raises ValueError if the fit is not convex in a."""
    if basis not in ("plus", "quadratic"):
        raise ValueError(f"basis must be 'plus' or 'quadratic', got {basis!r}")
    v = np.linspace(0.0, v_max, n_v)
    a = np.linspace(a_min, a_max, n_a)
    V, A = np.meshgrid(v, a, indexing="ij")
    F = vt_micro_fuel_rate(torch.from_numpy(V), torch.from_numpy(A), fuel_a_min, fuel_a_max).numpy()
    X = _features(V, A, deg, basis).reshape(-1, 4 * (deg + 1))
    keep = np.ones(X.shape[1], dtype=bool)
    if basis == "quadratic":  # no a+ column
        keep[2 * (deg + 1) : 3 * (deg + 1)] = False
    theta = np.zeros(X.shape[1])
    theta[keep] = np.linalg.lstsq(X[:, keep], F.ravel(), rcond=None)[0]
    res = F.ravel() - X @ theta
    s = FuelSurrogate(
        theta.reshape(4, deg + 1),
        float(1 - res.var() / F.var()),
        float(np.abs(res).max()),
        float(np.sqrt((res**2).mean())),
        v_max,
        a_min,
        a_max,
        basis,
    )
    c = s.coeffs(v)
    if (c[:, 2] < 0).any() or (c[:, 3] < 0).any():
        raise ValueError(
            f"mpc.fuel_deg: the fuel surrogate is not convex in a on [0, {v_max}] m/s "
            "(c2 or c3 < 0); lower mpc.fuel_deg or mpc.fuel_v_max"
        )
    return s
