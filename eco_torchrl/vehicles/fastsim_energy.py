"""A trajectory's energy under a FASTSim vehicle, with the rule that makes events comparable.

FASTSim's cycles start at rest; a car-following event starts moving. The rule (one for every vehicle
and every row): the event's speeds ``v_0..v_{L-1}`` (dt apart) are preceded by a **ramp** from rest to
``v_0`` at ``RAMP_ACCEL`` (``ramp_speeds``), the cycle is simulated whole, and the energy of the event
is the cumulative energy at its last step minus that at the ramp's end: the energy of the L-1 steps
``t = 0..L-2`` that every other fuel model counts. Every row of an event starts from the same recorded
state, so its ramp is the same trace and the removed part the same energy; what stays is the event's
own (``tests/test_fastsim.py``: a cruise's energy is additive over its length, the ramp cancels).

The energy is what the vehicle draws from its stores: the fuel's chemical energy (conventional) or
the battery's net chemical output (electric; regenerative braking charges it back). A hybrid's is
its **charge-sustaining fuel**: FASTSim's SOC balancing (iterating the initial SOC until the final
one equals it) does not converge on an event of a minute and would give every row its own start, so
the hybrid starts every event at FASTSim's own initial SOC (the middle of its window) and its net
battery output is charged at ``charge_factor``, the fuel that putting the energy back costs at the
engine's and the motor's peak efficiencies (the battery's net, ``battery_mj``, is reported beside
it): a row that drains the battery is not credited with the fuel it saved. Engines start warm (a car in traffic is mid-trip):
a thermal model's engine at its thermostat's opening temperature. A **trace miss** is a step where the car's achieved speed falls short of the trace by more
than ``MISS_TOL`` (a recorded acceleration beyond its power); FASTSim is told to allow them (it
would stop with an error) and they are counted, never silent. An event FASTSim cannot simulate at
all (it stops, e.g., when a hard braking asks an electric car's motor for more charging power than
it has, where a real car's friction brakes take the rest) is counted as failed and left out.
"""

from __future__ import annotations

import functools
import math
import sys
import time
import warnings

import numpy as np

from ..physics.vehicle_energy import FastsimError, _fastsim, vehicle_dict, vehicle_file, vehicle_files

__all__ = ["vehicle_file", "vehicle_files"]

RAMP_ACCEL = 1.0  # m/s^2: the ramp from rest to an event's first speed (every vehicle, every row)
MISS_TOL = 0.05  # m/s: a step whose achieved speed is this much below the trace is a trace miss
PETROL_MJ_PER_L = 43.2 * 0.742  # FASTSim's petrol (43.2 MJ/kg, the Ford Fusion file) x 742 g/L
MJ_PER_KWH = 3.6


@functools.lru_cache(maxsize=None)
def vehicle_info(name: str) -> dict:
    """{file, label, powertrain (Conv | HEV | BEV | ...), mass_kg} of a vehicle."""
    f = vehicle_file(name)
    d = vehicle_dict(name)
    return {
        "file": f,
        "label": str(d.get("name") or f.removesuffix(".yaml")),
        "powertrain": next(iter(d["pt_type"])),
        "mass_kg": float(d.get("mass_kilograms") or float("nan")),
    }


@functools.lru_cache(maxsize=None)
def _vehicle_dict(name: str) -> dict:
    """The vehicle's parameters as FASTSim reads them, made to start as a car in traffic does: a warm
    engine (a thermal model's engine at its thermostat's opening temperature, not a cold start) and a
    hybrid's SOC balancing off (see the module doc)."""
    d = vehicle_dict(name)
    for pt in d["pt_type"].values():
        if not isinstance(pt, dict):
            continue
        if "balance_soc" in pt.get("sim_params", {}):
            pt["sim_params"]["balance_soc"] = False
        thrml = (pt.get("fc") or {}).get("thrml") or {}
        for model in thrml.values() if isinstance(thrml, dict) else ():
            if isinstance(model, dict) and "tstat_te_sto_kelvin" in model and "state" in model:
                model["state"]["temperature_kelvin"] = model["tstat_te_sto_kelvin"]
    return d


@functools.lru_cache(maxsize=None)
def charge_factor(name: str) -> float | None:
    """A hybrid's fuel energy per joule of battery energy: 1 / (the engine's peak efficiency x the
    motor's), what putting a joule back into the battery costs at best; None for a vehicle without
    both an engine and a battery."""
    pt = next(iter(_vehicle_dict(name)["pt_type"].values()))
    if not isinstance(pt, dict) or not {"fc", "em", "res"} <= set(pt):
        return None
    fc = max(pt["fc"]["eff_interp_from_pwr_out"]["data"]["values"]["data"])
    em = max(pt["em"]["eff_interp_achieved"]["data"]["values"]["data"])
    return 1.0 / (float(fc) * float(em))


def ramp_speeds(v0: float, dt: float, accel: float = RAMP_ACCEL) -> np.ndarray:
    """The ramp from rest to ``v0``: K+1 speeds 0 .. v0 (K = ceil(v0 / (accel dt)), at least 1), evenly
    spaced, so it ends exactly at the event's first speed; the event follows from index K."""
    k = max(1, math.ceil(max(float(v0), 0.0) / (accel * dt) - 1e-9))
    return np.linspace(0.0, max(float(v0), 0.0), k + 1)


def _history(d: dict, powertrain: str, part: str, key: str):
    h = d.get(f"veh.pt_type.{powertrain}.{part}.history.{key}")
    return None if h is None else np.asarray(h, dtype=np.float64)


def _run(name: str, trace: np.ndarray, dt: float, k: int) -> tuple[float, float, int]:
    """FASTSim on the speed ``trace`` (the ramp's end at index ``k``): (fuel MJ, battery net MJ, trace
    misses) over the steps after ``k``."""
    fsim = _fastsim()
    n = len(trace)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        veh = fsim.Vehicle.from_dict(_vehicle_dict(name))
        veh.set_save_interval(1)
        cyc = fsim.Cycle.from_dict(
            {
                "time_seconds": (np.arange(n) * dt).tolist(),
                "speed_meters_per_second": trace.tolist(),
                "grade": [0.0] * n,
            }
        )
        params = fsim.SimParams.default().to_dict()
        params["trace_miss_opts"] = "Allow"
        sd = fsim.SimDrive(veh, cyc, fsim.SimParams.from_dict(params))
        try:
            sd.run()
        except Exception as e:  # noqa: BLE001 - FASTSim's Rust errors arrive as plain exceptions
            raise FastsimError(f"FASTSim ({name}) failed: {' '.join(str(e).splitlines()[:2])}") from e
        d = sd.to_dict(flatten=True)
    pt = vehicle_info(name)["powertrain"]
    fuel = _history(d, pt, "fc", "energy_fuel_joules")
    batt = _history(d, pt, "res", "energy_out_chemical_joules")
    if fuel is None and batt is None:
        raise FastsimError(f"FASTSim ({name}): no fuel or battery energy in the results (powertrain {pt})")

    def window(h):
        return 0.0 if h is None else float(h[n - 1] - h[k]) / 1e6

    ach = np.asarray(d["veh.history.speed_ach_meters_per_second"], dtype=np.float64)
    return window(fuel), window(batt), int((ach[k + 1 :] < trace[k + 1 :] - MISS_TOL).sum())


def event_energy(name: str, v: np.ndarray, dt: float) -> dict:
    """One event's energy under vehicle ``name`` (see the module doc): {energy_mj, fuel_mj, battery_mj,
    miss_steps} for the speeds ``v`` [L] (m/s, dt apart; L >= 2). A hybrid's ``energy_mj`` is its
    charge-sustaining fuel, ``fuel_mj + charge_factor x battery_mj``."""
    v = np.clip(np.asarray(v, dtype=np.float64), 0.0, None)
    if v.ndim != 1 or len(v) < 2:
        raise FastsimError(f"an event needs at least 2 speeds, got shape {v.shape}")
    ramp = ramp_speeds(float(v[0]), dt)
    k = len(ramp) - 1
    trace = np.concatenate([ramp, v[1:]])
    fuel, batt, miss = _run(name, trace, dt, k)
    factor = charge_factor(name)
    energy = fuel + batt * (1.0 if factor is None else factor)
    return {"energy_mj": energy, "fuel_mj": fuel, "battery_mj": batt, "miss_steps": miss}


def energies(name: str, speeds: list, dt: float, progress: bool = False) -> dict[str, np.ndarray]:
    """``event_energy`` of every event's speeds in ``speeds``: {key: [N]}, plus ``failed`` [N]: an event
    FASTSim could not simulate (it stops on some states, e.g. a braking power beyond an electric car's
    charge limit) has NaN energies and failed = 1, to be left out of the comparisons and counted. A
    progress line on stderr every few seconds when ``progress``."""
    keys = ("energy_mj", "fuel_mj", "battery_mj", "miss_steps")
    out = {k: np.zeros(len(speeds)) for k in (*keys, "failed")}
    t_last = time.perf_counter()
    for i, v in enumerate(speeds):
        try:
            e = event_energy(name, v, dt)
        except FastsimError as err:
            e = dict.fromkeys(keys, float("nan")) | {"miss_steps": 0}
            out["failed"][i] = 1
            if progress:
                print(
                    f"[eco_torchrl] FASTSim {name}: event {i} not simulated ({err})"[:300], file=sys.stderr, flush=True
                )
        for key, x in e.items():
            out[key][i] = x
        if progress and time.perf_counter() - t_last > 5:
            print(f"[eco_torchrl] FASTSim {name}: {i + 1}/{len(speeds)} events", file=sys.stderr, flush=True)
            t_last = time.perf_counter()
    return out


def amount(name: str, energy_mj: float) -> tuple[float, str]:
    """What an energy (``event_energy``'s ``energy_mj``) stands for: kWh from the battery (electric) or
    litres of petrol (conventional; a hybrid's charge-sustaining fuel)."""
    if vehicle_info(name)["powertrain"] == "BEV":
        return energy_mj / MJ_PER_KWH, "kWh"
    return energy_mj / PETROL_MJ_PER_L, "L"
