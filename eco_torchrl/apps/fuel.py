"""python -m eco_torchrl.fuel_report {calibrate,grid,surrogate,energy} [overrides]

``calibrate [overrides, e.g. data=ngsim]``: the human mean fuel rates that balance the reward's fuel term
(``FuelModel.human_mean_rate``; with FASTSim installed, the power models' ``POWER_HUMAN_MEAN_W``),
measured on the training events. ``grid``: the torch PHEMlight5
against SUMO on a (v, a) grid (exit 1 when they differ by 1 % or more). ``surrogate``: the eco MPC's
convex fuel surrogate, both fits' quality on the default region (the numbers quoted in docs/mpc.md).
``energy [overrides, e.g. data=ngsim]``: the torch power model of every FASTSim vehicle against FASTSim
itself on the recorded humans of the test events (the errors quoted in docs/energy.md).
"""

from __future__ import annotations

import sys

from ..control.fuel_surrogate import fit_fuel_surrogate
from ..data import build_splits
from ..evaluation.fuel import grid_check, human_mean_rates, power_model_errors
from ..physics.fuel_models import FUEL_MODELS, POWER_PREFIX, fuel_model
from ..physics.vehicle_energy import FastsimError, have_fastsim, vehicle_files, vehicle_params
from .common import reported, subcommand, tool, typed
from .config import compose


@tool
def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    got = subcommand(argv, __doc__, ("calibrate", "grid", "surrogate", "energy"))
    if isinstance(got, int):
        return got
    argv = [got[0], *got[1]]
    with reported():
        if argv[0] == "grid":
            return 0 if grid_check() < 0.01 else 1
        if argv[0] == "surrogate":
            return surrogate()
        cfg = typed(compose("evaluate", argv[1:]))
        sp = build_splits(cfg.data)
        if argv[0] == "energy":
            return energy(sp, cfg.env)
        names = [n for n, m in FUEL_MODELS.items() if m.torch_rate is not None]
        print(f"[eco_torchrl] {sp.describe()}; human mean fuel rates on the training events (steps 0..L-2):")
        r = human_mean_rates(sp.train, names, float(cfg.env.dt), float(cfg.env.fuel_a_min), float(cfg.env.fuel_a_max))
        for n in names:
            m = FUEL_MODELS[n]
            print(
                f"  {n:12s} {r[n]:.7g} {m.unit}/s  ({r[n] * m.grams:.4f} g/s; ratio to vt_micro {r[n] / r['vt_micro']:.6f};"
                f" registry {m.human_mean_rate})"
            )
        if have_fastsim():  # the power models of FASTSim's vehicles (physics/vehicle_energy.py)
            power = [POWER_PREFIX + f.removesuffix(".yaml") for f in vehicle_files()]
            r = human_mean_rates(sp.train, power, float(cfg.env.dt))
            print("[eco_torchrl] the power models' human mean (W), POWER_HUMAN_MEAN_W:")
            for n in power:
                print(f"  {n[len(POWER_PREFIX) :]!r}: {r[n]:.7g},  # registry {fuel_model(n).human_mean_rate}")
    return 0


def energy(sp, env_cfg) -> int:
    """The torch power model against FASTSim on the test humans, per vehicle (needs FASTSim)."""
    if not have_fastsim():
        raise FastsimError("fuel_report energy compares against FASTSim: pip install -e '.[fastsim]'")
    vehicles = [f.removesuffix(".yaml") for f in vehicle_files()]
    print(f"[eco_torchrl] {sp.describe()}; the torch power model vs FASTSim on the recorded humans of the test events:")
    for veh, e in power_model_errors(sp.test, vehicles, env_cfg, progress=True).items():
        print(
            f"  {veh!r} ({vehicle_params(veh).kind}): total {e['total_pct']:+.2f} % ({e['torch_mj']:.2f} vs "
            f"{e['fastsim_mj']:.2f} MJ, {e['events']} events); per event median {e['median_pct']:+.2f} %, "
            f"5-95 % {e['p5_pct']:+.2f} .. {e['p95_pct']:+.2f} %"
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
