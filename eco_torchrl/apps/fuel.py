"""python -m eco_torchrl.fuel_report {calibrate,grid,surrogate} [overrides]

``calibrate [overrides, e.g. data=ngsim]``: the human mean fuel rates that balance the reward's fuel term
(``FuelModel.human_mean_rate``), measured on the training events. ``grid``: the torch PHEMlight5
against SUMO on a (v, a) grid (exit 1 when they differ by 1 % or more). ``surrogate``: the eco MPC's
convex fuel surrogate, both fits' quality on the default region (the numbers quoted in docs/mpc.md).
"""

from __future__ import annotations

import sys

from ..control.fuel_surrogate import fit_fuel_surrogate
from ..data import build_splits
from ..evaluation.fuel import grid_check, human_mean_rates
from ..physics.fuel_models import FUEL_MODELS
from .common import checked, reported, subcommand, tool, typed
from .config import compose


@tool
def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    got = subcommand(argv, __doc__, ("calibrate", "grid", "surrogate"))
    if isinstance(got, int):
        return got
    argv = [got[0], *got[1]]
    with reported():
        if argv[0] == "grid":
            return 0 if grid_check() < 0.01 else 1
        if argv[0] == "surrogate":
            return surrogate()
        cfg = typed(checked(compose("evaluate", argv[1:])))
        sp = build_splits(cfg.data)
        names = [n for n, m in FUEL_MODELS.items() if m.torch_rate is not None]
        print(f"[eco_torchrl] {sp.describe()}; human mean fuel rates on the training events (steps 0..L-2):")
        r = human_mean_rates(sp.train, names, float(cfg.env.dt), float(cfg.env.fuel_a_min), float(cfg.env.fuel_a_max))
        for n in names:
            m = FUEL_MODELS[n]
            print(
                f"  {n:12s} {r[n]:.7g} {m.unit}/s  ({r[n] * m.grams:.4f} g/s; ratio to vt_micro {r[n] / r['vt_micro']:.6f};"
                f" registry {m.human_mean_rate})"
            )
    return 0


def surrogate() -> int:
    """Print both fits' quality on the default region (the numbers quoted in the docs)."""
    for basis in ("quadratic", "plus"):
        s = fit_fuel_surrogate(basis=basis)
        print(s.describe())
    s = fit_fuel_surrogate()
    for v in (0.0, 5.0, 10.0, 15.0, 20.0):
        c = s.coeffs(v)
        print(f"  v = {v:4.1f} m/s: c0 {c[0]:.3f}, c1 {c[1]:.3f}, c2 {c[2]:.3f}, c3 {c[3]:.3f}")
    return 0
