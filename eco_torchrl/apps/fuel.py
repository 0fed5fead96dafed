"""python -m eco_torchrl.fuel_report {calibrate,grid} [overrides]

``calibrate [overrides, e.g. data=ngsim]``: the human mean fuel rates that balance the reward's fuel term
(``FuelModel.human_mean_rate``), measured on the training events. ``grid``: the torch PHEMlight5
against SUMO on a (v, a) grid (exit 1 when they differ by 1 % or more).
"""

from __future__ import annotations

import sys

from ..data import build_splits
from ..evaluation.fuel import grid_check, human_mean_rates
from ..physics.fuel_models import FUEL_MODELS
from .common import checked, reported, tool, typed
from .config import compose


@tool
def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ("calibrate", "grid"):
        print(__doc__)
        return 2
    with reported():
        if argv[0] == "grid":
            return 0 if grid_check() < 0.01 else 1
        cfg = typed(checked(compose("evaluate", argv[1:])))
        sp = build_splits(cfg.data)
        names = [n for n, m in FUEL_MODELS.items() if m.torch_rate is not None]
        print(f"[eco_torchrl] {sp.describe()}; human mean fuel rates on the training events (steps 0..L-2):")
        r = human_mean_rates(sp.train, names, float(cfg.env.dt), float(cfg.env.fuel_a_min), float(cfg.env.fuel_a_max))
        for n in names:
            m = FUEL_MODELS[n]
            print(f"  {n:12s} {r[n]:.7g} {m.unit}/s  ({r[n] * m.grams:.4f} g/s; ratio to vt_micro {r[n] / r['vt_micro']:.6f};"
                  f" registry {m.human_mean_rate})")
    return 0
