"""The ``platoon`` block of every model row: the human drivers behind it (``physics/platoon.py``), the
fuel of each position and of the string under every fuel model, its saving against the same string
behind the recorded human, and the string's oscillations and safety (docs/platoon.md).

The baseline of a row's string is the ``human`` row's: the recorded follower with the same drivers
behind it. Savings compare the events that neither the row's controlled car nor the recorded one
ended in a collision (``events_compared``, as every saving of the main table); a collision behind
is counted (``collisions_behind``, per position) and never removes an event.
"""

from __future__ import annotations

import math

import torch

from ..params import IDMParams, PlatoonParams
from ..physics.fuel_models import fuel_model
from ..physics.platoon import humans_behind, simulate_behind, string_stats
from .fuel import LABELS, per_event_fuel_g


def _saving(a: float, b: float) -> float:
    return 100.0 * (1.0 - a / b) if b > 0 else float("nan")


def behind_trajectories(trajs: dict[str, dict], params: PlatoonParams, driver: IDMParams, env_cfg) -> dict[str, dict]:
    """The drivers behind every row of ``trajs`` ({row: trajectory of the controlled car}), all rows' events
    in one [rows x N, k] batch: {row: ``simulate_behind``'s dict}."""
    k = humans_behind(params.pattern)
    rows = list(trajs)
    V = torch.cat([trajs[r]["v"] for r in rows])
    L = torch.cat([trajs[r]["length"] for r in rows])
    out = simulate_behind(V, L, k, params, driver, float(env_cfg.dt), str(env_cfg.gap_update))
    n = [int(trajs[r]["length"].numel()) for r in rows]
    split = {key: out[key].split(n) for key in out}
    return {r: {key: split[key][i] for key in out} for i, r in enumerate(rows)}


def _positions(traj: dict, behind: dict) -> list[dict]:
    """The string's cars as trajectories of their own (position 0: the controlled car)."""
    cars = [{"v": traj["v"], "accel": traj["accel"], "gap": traj["gap"], "length": traj["length"]}]
    for p in range(behind["v"].shape[1]):
        cars.append({"v": behind["v"][:, p], "accel": behind["accel"][:, p], "gap": behind["gap"][:, p],
                     "length": traj["length"]})
    return cars


def platoon_blocks(trajs: dict[str, dict], es, params: PlatoonParams, driver: IDMParams, env_cfg,
                   fuel_names: list[str], ref: str = "human", progress: bool = False,
                   behind: dict | None = None) -> dict[str, dict]:
    """{row: platoon block} for every row of ``trajs`` (which must hold ``ref``, the recorded humans);
    ``behind``: their ``behind_trajectories``, if already simulated."""
    if ref not in trajs:
        raise ValueError(f"platoon_blocks: the baseline row '{ref}' is missing (rows: {sorted(trajs)})")
    behind = behind_trajectories(trajs, params, driver, env_cfg) if behind is None else behind
    k = humans_behind(params.pattern)
    names = list(dict.fromkeys(["vt_micro", *fuel_names]))
    cars = {f"{row}#{p}": car for row in trajs for p, car in enumerate(_positions(trajs[row], behind[row]))}
    fuel, dist = per_event_fuel_g(cars, names, env_cfg, progress=progress)  # {row#p: {model: [N] g}}
    dt = float(env_cfg.dt)
    lead = es.td["v_lead"]
    c_ref = dist[f"{ref}#0"][1]
    out = {}
    for row, traj in trajs.items():
        st = string_stats(traj["v"], traj["accel"], behind[row], lead, traj["length"], dt)
        ok = ~(dist[f"{row}#0"][1] | c_ref)
        lead_v, lead_a = float(st["lead_speed_std"]), float(st["lead_accel_std"])
        positions = []
        for p in range(k + 1):
            key = f"{row}#{p}"
            positions.append({
                "position": p, "role": "av" if p == 0 else "human",
                "distance_km": float(dist[key][0].sum()) / 1000,
                "fuel_total_g": {n: float(fuel[key][n].sum()) for n in names},
                "speed_amplification": float(st["speed_std"][p]) / lead_v if lead_v > 0 else float("nan"),
                "accel_amplification": float(st["accel_std"][p]) / lead_a if lead_a > 0 else float("nan"),
                "collisions": 0 if p == 0 else int(st["collisions"][p - 1]),
            })
        string = {}
        behind_p, all_p = range(1, k + 1), range(k + 1)

        def tot(r, ps, n, ok=ok):
            """Fuel (g) of row ``r``'s positions ``ps`` under model ``n`` over the compared events."""
            return sum(float(fuel[f"{r}#{p}"][n][ok].sum()) for p in ps)

        for n in names:
            km = sum(float(dist[f"{row}#{p}"][0].sum()) for p in all_p) / 1000
            string[n] = {
                "fuel_total_g": sum(positions[p]["fuel_total_g"][n] for p in all_p),
                "fuel_per_km_g": sum(positions[p]["fuel_total_g"][n] for p in all_p) / km if km > 0 else float("nan"),
                "saving_vs_baseline_pct": _saving(tot(row, all_p, n), tot(ref, all_p, n)),
                "behind_saving_vs_baseline_pct": _saving(tot(row, behind_p, n), tot(ref, behind_p, n)) if k else float("nan"),
                "own_saving_vs_baseline_pct": _saving(tot(row, [0], n), tot(ref, [0], n)),
            }
        d_last, d_last_ref = float(dist[f"{row}#{k}"][0][ok].sum()), float(dist[f"{ref}#{k}"][0][ok].sum())
        out[row] = {
            "pattern": params.pattern, "driver": params.driver, "humans_behind": k,
            "events_compared": int(ok.sum()),
            "string": string,
            "positions": positions,
            "last_car_distance_vs_baseline_pct": 100.0 * (d_last / d_last_ref - 1.0) if d_last_ref > 0 else float("nan"),
            "speed_amplification_last": positions[-1]["speed_amplification"],
            "accel_amplification_last": positions[-1]["accel_amplification"],
            "gap_min_behind": float(st["gap_min"]), "ttc_min_behind": float(st["ttc_min"]),
            "accel_min_behind": float(st["accel_min"]),
            "collisions_behind": int(st["collisions"].sum()),
        }
    return out


def add_platoon(result: dict, trajs: dict[str, dict], es, params: PlatoonParams, driver: IDMParams, env_cfg,
                fuel_names: list[str], behind: dict | None = None) -> dict:
    """Put ``platoon_blocks`` into ``result["models"][row]["platoon"]`` (metrics.json) when the pattern has
    cars behind the controlled one (``"av"`` alone: nothing changes)."""
    if humans_behind(params.pattern) == 0:
        return result
    for row, block in platoon_blocks(trajs, es, params, driver, env_cfg, fuel_names, behind=behind).items():
        result["models"][row]["platoon"] = block
    result["platoon"] = {"pattern": params.pattern, "driver": params.driver, "b_max": params.b_max}
    return result


HARD_BRAKE = 3.0  # m/s^2: "hard braking" of a car behind, about 0.3 g (the threshold naturalistic-driving studies use)


def string_entry(traj: dict, behind: dict, v_lead, env_cfg) -> dict:
    """The string behind one model over one set of events with no human baseline (a stress family): the
    cars behind's VT-Micro fuel per km (mL/km), their share of steps braking harder than ``HARD_BRAKE``,
    the last car's speed and acceleration amplification over the leader's, the smallest gap and TTC and
    the hardest braking behind, and the collisions behind (per position and in all)."""
    k = behind["v"].shape[1]
    st = string_stats(traj["v"], traj["accel"], behind, v_lead, traj["length"], float(env_cfg.dt))
    cars = {p: car for p, car in enumerate(_positions(traj, behind)) if p > 0}
    fuel, dist = per_event_fuel_g(cars, ["vt_micro"], env_cfg, progress=False)
    ml = sum(float(fuel[p]["vt_micro"].sum()) for p in cars) / fuel_model("vt_micro").grams  # g -> VT-Micro's mL
    km = sum(float(dist[p][0].sum()) for p in cars) / 1000.0
    step_m = torch.arange(behind["accel"].shape[-1])[None] < (traj["length"] - 1)[:, None]
    hard = (behind["accel"] < -HARD_BRAKE) & step_m[:, None]
    lead_v, lead_a = float(st["lead_speed_std"]), float(st["lead_accel_std"])
    return {
        "humans_behind": k,
        "behind_fuel_per_km_ml": ml / km if km > 0 else float("nan"), "behind_distance_km": km,
        "behind_hard_brake_frac": float(hard.sum()) / max(1, int(step_m.sum()) * k),
        "speed_amplification_last": float(st["speed_std"][-1]) / lead_v if lead_v > 0 else float("nan"),
        "accel_amplification_last": float(st["accel_std"][-1]) / lead_a if lead_a > 0 else float("nan"),
        "gap_min_behind": float(st["gap_min"]), "ttc_min_behind": float(st["ttc_min"]),
        "accel_min_behind": float(st["accel_min"]),
        "collisions_behind": int(st["collisions"].sum()),
        "collisions_by_position": [int(c) for c in st["collisions"]],
    }


def _f(x, nd):
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def markdown_platoon(result: dict) -> str:
    """The string's table: per row, the saving of the string, of the cars behind and of the car itself
    against the recorded human's string (VT-Micro), the last car's distance, the oscillations of the
    last car over the leader's, and the safety behind."""
    rows = {n: m["platoon"] for n, m in result["models"].items() if "platoon" in m}
    if not rows:
        return ""
    first = next(iter(rows.values()))
    lines = [f"\nThe string behind the recorded leader: '{first['pattern']}' (drivers behind: IDM {first['driver']}); "
             "savings against the same string behind the recorded human, VT-Micro.", "",
             "| model | string saving | cars behind saving | own saving | last car distance vs baseline | "
             "speed ampl. last | accel ampl. last | min gap behind (m) | min TTC behind (s) | hardest braking behind "
             "(m/s^2) | collisions behind |",
             "|" + "---|" * 11]
    for name, b in rows.items():
        s = b["string"]["vt_micro"]
        lines.append(f"| {name} | {_f(s['saving_vs_baseline_pct'], 2)} % | {_f(s['behind_saving_vs_baseline_pct'], 2)} % | "
                     f"{_f(s['own_saving_vs_baseline_pct'], 2)} % | {_f(b['last_car_distance_vs_baseline_pct'], 2)} % | "
                     f"{_f(b['speed_amplification_last'], 3)} | {_f(b['accel_amplification_last'], 3)} | "
                     f"{_f(b['gap_min_behind'], 2)} | {_f(b['ttc_min_behind'], 2)} | {_f(b['accel_min_behind'], 2)} | "
                     f"{b['collisions_behind']} |")
    others = [n for n in first["string"] if n != "vt_micro"]
    if others:
        lines += ["", "String saving vs its baseline under each fuel model (cars behind in brackets):", "",
                  "| model | " + " | ".join(LABELS.get(n, n) for n in others) + " |", "|" + "---|" * (len(others) + 1)]
        for name, b in rows.items():
            cells = [f"{_f(b['string'][n]['saving_vs_baseline_pct'], 2)} % "
                     f"({_f(b['string'][n]['behind_saving_vs_baseline_pct'], 2)} %)" for n in others]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
