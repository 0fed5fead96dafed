"""The ``platoon`` block of every model row: the string of cars behind the recorded leader
(``platoon.pattern``: controlled cars and human drivers, ``physics/platoon.py``), the fuel of each
position and of the string under every fuel model, its saving against the baseline string, and the
string's oscillations and safety (docs/platoon.md).

Driving a string (``drive_string``): front to back, a run of human drivers is one batched simulation
behind the car ahead of it (``simulate_behind``); a controlled car is its model driven through the
env over events whose leader is the car ahead (``following_events``; the recorded leader for the
first position). The drivers react only to the car ahead, so each car is driven after the one ahead.

The baseline of a row's string is the ``human`` row's: the recorded follower where the pattern puts a
controlled car first, the human drivers' model at every other position. Savings compare the events
that no controlled car of the row or of the baseline ended in a collision (``events_compared``, as every
saving of the main table); a collision of a human driver is counted (``collisions_behind``) and never
removes an event.
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import torch
from tensordict import TensorDict

from ..data import EventSet
from ..params import IDMParams, PlatoonParams
from ..physics.fuel_models import fuel_model
from ..physics.platoon import equilibrium_gap, parse_pattern, runs, simulate_behind, string_stats
from .fuel import LABELS, per_event_fuel_g

ORACLE = (
    "oracle"  # the oracle's row (evaluate.py oracle=<dir>): every share of a saving (the car's, the string's) is of its
)
HARD_BRAKE = 3.0  # m/s^2: "hard braking" of a car behind, about 0.3 g (the threshold naturalistic-driving studies use)

Drive = Callable[[EventSet], dict]  # a controlled model: events -> its trajectory (``env.rollout``'s dict)


def _saving(a: float, b: float) -> float:
    return 100.0 * (1.0 - a / b) if b > 0 else float("nan")


def following_events(es: EventSet, v_ahead: torch.Tensor, length: torch.Tensor, gap0: torch.Tensor) -> EventSet:
    """``es`` with the car ahead (speeds ``v_ahead`` [N, T]) as the leader, over ``length`` [N] states: a
    controlled car inside a string starts at that car's speed and ``gap0`` [N] behind it, with no
    acceleration before (no recorded follower: its ``v``, ``gap``, ``rel`` rows hold that start), and no
    gap jumps (the recorded cut-ins are the first position's)."""
    N, T = v_ahead.shape
    v0 = v_ahead[:, :1].double().expand(N, T)
    td = TensorDict(
        {
            "gap": gap0.double()[:, None].expand(N, T).clone(),
            "v": v0.clone(),
            "rel": (v_ahead.double() - v0).clone(),
            "v_lead": v_ahead.double().clone(),
            "length": length.clone(),
            "event_id": es.td["event_id"].clone(),
            "lead_jump": torch.zeros(N, T, dtype=torch.float64),
        },
        batch_size=[N],
    )
    return EventSet(td, list(es.names), f"{es.source} (behind a car of the string)")


def string_key(params: PlatoonParams) -> dict | None:
    """What a string's oracle is solved for, as its file records it (None: the car alone, ``av``)."""
    if parse_pattern(params.pattern) == ["av"]:
        return None
    return {"pattern": " ".join(params.pattern.split()), "driver": str(params.driver), "b_max": float(params.b_max)}


def _car(v, accel, gap, rel, length) -> dict:
    return {"v": v, "accel": accel, "gap": gap, "rel": rel, "length": length}


def drive_string(
    roles: list[str],
    es: EventSet,
    params: PlatoonParams,
    driver: IDMParams,
    env_cfg,
    drive: Optional[Drive] = None,
    first: dict | None = None,
) -> list[dict]:
    """The cars of a string (``roles``, front to back) behind the recorded leader of ``es``: one dict of
    [N, T] ``v, accel, gap, rel`` and [N] ``length`` per position. ``first``: the first position's
    trajectory when a controlled car leads and it is already driven; ``drive``: the controlled model for
    every other controlled position (None: the pattern must need none). A controlled car's collision ends
    its event there for every car behind it."""
    dt, upd = float(env_cfg.dt), str(env_cfg.gap_update)
    ahead, length = es.td["v_lead"].double(), es.length
    cars: list[dict] = []
    for role, n in runs(roles):
        p = len(cars)
        if role == "human":
            start = (es.td["v"][:, 0], es.td["gap"][:, 0]) if p == 0 else None  # the recorded follower's start
            b = simulate_behind(
                ahead, length, n, params, driver, dt, upd, start=start, lead_jump=es.td["lead_jump"] if p == 0 else None
            )
            cars += [_car(b["v"][:, i], b["accel"][:, i], b["gap"][:, i], b["rel"][:, i], length) for i in range(n)]
        else:
            for _ in range(n):
                if len(cars) == 0 and first is not None:
                    tr = first
                else:
                    if drive is None:
                        raise ValueError(f"drive_string: a controlled car at position {len(cars)} needs its model")
                    ev = es if not cars else following_events(es, ahead, length, equilibrium_gap(ahead[:, 0], driver))
                    tr = drive(ev)
                length = tr["length"]
                cars.append(
                    _car(tr["v"].double(), tr["accel"].double(), tr["gap"].double(), tr["rel"].double(), length)
                )
        ahead = cars[-1]["v"]
    return cars


def baseline_roles(roles: list[str]) -> list[str]:
    """The human row's string: the recorded follower first where a controlled car leads, the drivers'
    model at every other controlled position."""
    return [r if (i == 0 and r == "av") else "human" for i, r in enumerate(roles)]


def string_cars(
    trajs: dict[str, dict],
    es: EventSet,
    params: PlatoonParams,
    driver: IDMParams,
    env_cfg,
    drives: dict[str, Optional[Drive]],
    ref: str = "human",
) -> dict[str, list[dict]]:
    """Every row's string ({row: ``drive_string``'s cars}): ``trajs`` holds each row's car driven over
    ``es`` (the first position), ``drives`` each row's model for the other controlled positions (None:
    a replayed plan, e.g. the oracle's; such a row gets a string only where no other position is
    controlled)."""
    roles = parse_pattern(params.pattern)
    out = {}
    for row, tr in trajs.items():
        r = baseline_roles(roles) if row == ref else roles
        controlled_later = "av" in r[1:] or (r[0] == "human" and "av" in r)
        if controlled_later and drives.get(row) is None and row != ref:
            continue
        out[row] = drive_string(r, es, params, driver, env_cfg, drives.get(row), tr if r[0] == "av" else None)
    return out


def platoon_blocks(
    cars: dict[str, list[dict]],
    es: EventSet,
    params: PlatoonParams,
    env_cfg,
    fuel_names: list[str],
    ref: str = "human",
    progress: bool = False,
) -> dict[str, dict]:
    """{row: platoon block} of every row's string (``string_cars``; it must hold ``ref``)."""
    if ref not in cars:
        raise ValueError(f"platoon_blocks: the baseline row '{ref}' is missing (rows: {sorted(cars)})")
    roles = parse_pattern(params.pattern)
    P = len(roles)
    first_av = roles.index("av")
    behind_p = list(range(first_av + 1, P))
    # the string's blocks count grams: the real vehicles' energy models (MJ, no grams) are in the main table only
    names = list(dict.fromkeys(["vt_micro", *(n for n in fuel_names if not fuel_model(n).is_energy)]))
    flat = {f"{row}#{p}": car for row, cs in cars.items() for p, car in enumerate(cs)}
    fuel, dist = per_event_fuel_g(flat, names, env_cfg, progress=progress)  # {row#p: {model: [N] g}}
    dt = float(env_cfg.dt)

    def controlled_collided(row):
        r = baseline_roles(roles) if row == ref else roles
        c = torch.zeros(len(es), dtype=torch.bool)
        for p, role in enumerate(r):
            if role == "av":
                c |= dist[f"{row}#{p}"][1]
        return c

    c_ref = controlled_collided(ref)
    out = {}
    for row, cs in cars.items():
        own = baseline_roles(roles) if row == ref else roles
        st = string_stats(cs, es.td["v_lead"], es.length, first_av + 1, dt)
        ok = ~(controlled_collided(row) | c_ref)
        lead_v, lead_a = float(st["lead_speed_std"]), float(st["lead_accel_std"])

        def tot(r, ps, n, ok=ok):
            """Fuel (g) of row ``r``'s positions ``ps`` under model ``n`` over the compared events."""
            return sum(float(fuel[f"{r}#{p}"][n][ok].sum()) for p in ps)

        positions = [
            {
                "position": p,
                "role": own[p],
                "distance_km": float(dist[f"{row}#{p}"][0].sum()) / 1000,
                "fuel_total_g": {n: float(fuel[f"{row}#{p}"][n].sum()) for n in names},
                "speed_amplification": float(st["speed_std"][p]) / lead_v if lead_v > 0 else float("nan"),
                "accel_amplification": float(st["accel_std"][p]) / lead_a if lead_a > 0 else float("nan"),
                "collisions": int(dist[f"{row}#{p}"][1].sum()),  # (per_event_fuel_g's collided flag)
            }
            for p in range(P)
        ]
        humans = [p for p in range(P) if roles[p] == "human"]
        string = {}
        for n in names:
            km = sum(q["distance_km"] for q in positions)
            total = sum(q["fuel_total_g"][n] for q in positions)
            string[n] = {
                "fuel_total_g": total,
                "fuel_per_km_g": total / km if km > 0 else float("nan"),
                "saving_vs_baseline_pct": _saving(tot(row, range(P), n), tot(ref, range(P), n)),
                "behind_saving_vs_baseline_pct": _saving(tot(row, behind_p, n), tot(ref, behind_p, n))
                if behind_p
                else float("nan"),
                "humans_saving_vs_baseline_pct": _saving(tot(row, humans, n), tot(ref, humans, n))
                if humans
                else float("nan"),
                "own_saving_vs_baseline_pct": _saving(tot(row, [first_av], n), tot(ref, [first_av], n)),
            }
        last = P - 1
        d_last = float(dist[f"{row}#{last}"][0][ok].sum())
        d_last_ref = float(dist[f"{ref}#{last}"][0][ok].sum())
        out[row] = {
            "pattern": params.pattern,
            "driver": params.driver,
            "cars": P,
            "controlled": roles.count("av"),
            "humans_behind": len(behind_p),
            "events_compared": int(ok.sum()),
            "string": string,
            "positions": positions,
            "last_car_distance_vs_baseline_pct": 100.0 * (d_last / d_last_ref - 1.0)
            if d_last_ref > 0
            else float("nan"),
            "speed_amplification_last": positions[-1]["speed_amplification"],
            "accel_amplification_last": positions[-1]["accel_amplification"],
            "gap_min_behind": float(st["gap_min"]),
            "ttc_min_behind": float(st["ttc_min"]),
            "accel_min_behind": float(st["accel_min"]),
            "collisions_behind": int(st["collisions"].sum()),
        }
    if ORACLE in out:  # every row's share of the string saving the oracle row (the string's, or the car's) gets
        best = out[ORACLE]["string"]["vt_micro"]["saving_vs_baseline_pct"]
        for b in out.values():
            s = b["string"]["vt_micro"]["saving_vs_baseline_pct"]
            b["string_saving_share_of_oracle"] = s / best if best > 0 else float("nan")
    return out


def add_platoon(
    result: dict, cars: dict[str, list[dict]], es: EventSet, params: PlatoonParams, env_cfg, fuel_names: list[str]
) -> dict:
    """Put ``platoon_blocks`` into ``result["models"][row]["platoon"]`` (metrics.json); rows without a
    string (``string_cars``) are named in ``result["platoon"]["rows_without_string"]``."""
    for row, block in platoon_blocks(cars, es, params, env_cfg, fuel_names).items():
        result["models"][row]["platoon"] = block
    result["platoon"] = {
        "pattern": params.pattern,
        "driver": params.driver,
        "b_max": params.b_max,
        "rows_without_string": [r for r in result["models"] if r not in cars],
    }
    return result


def string_entry(cars: list[dict], es: EventSet, env_cfg, first_behind: int = 1) -> dict:
    """The string behind one model over one set of events with no human baseline (a stress family):
    the cars behind the first controlled car: their VT-Micro fuel per km (mL/km), their share of steps
    braking harder than ``HARD_BRAKE``, the last car's speed and acceleration amplification over the
    leader's, the smallest gap and TTC and the hardest braking behind, and the collisions behind
    (``first_behind``: the position after the first controlled car)."""
    st = string_stats(cars, es.td["v_lead"], es.length, first_behind, float(env_cfg.dt))
    behind = {p: car for p, car in enumerate(cars) if p >= first_behind}
    fuel, dist = per_event_fuel_g(behind, ["vt_micro"], env_cfg, progress=False)
    ml = sum(float(fuel[p]["vt_micro"].sum()) for p in behind) / fuel_model("vt_micro").grams  # g -> VT-Micro's mL
    km = sum(float(dist[p][0].sum()) for p in behind) / 1000.0
    T = cars[0]["v"].shape[1]
    steps = [torch.arange(T)[None] < (c["length"] - 1)[:, None] for c in behind.values()]
    hard = sum(int(((c["accel"] < -HARD_BRAKE) & m).sum()) for c, m in zip(behind.values(), steps))
    n_steps = sum(int(m.sum()) for m in steps)
    lead_v, lead_a = float(st["lead_speed_std"]), float(st["lead_accel_std"])
    return {
        "humans_behind": len(behind),
        "behind_fuel_per_km_ml": ml / km if km > 0 else float("nan"),
        "behind_distance_km": km,
        "behind_hard_brake_frac": hard / max(1, n_steps),
        "speed_amplification_last": float(st["speed_std"][-1]) / lead_v if lead_v > 0 else float("nan"),
        "accel_amplification_last": float(st["accel_std"][-1]) / lead_a if lead_a > 0 else float("nan"),
        "gap_min_behind": float(st["gap_min"]),
        "ttc_min_behind": float(st["ttc_min"]),
        "accel_min_behind": float(st["accel_min"]),
        "collisions_behind": int(st["collisions"].sum()),
        "collisions_by_position": [int(c) for c in st["collisions"]],
    }


def _f(x, nd):
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def markdown_platoon(result: dict) -> str:
    """The string's table: per row, the saving of the string, of the cars behind the first controlled
    car and of that car itself against the baseline string (VT-Micro), the last car's distance, the
    last car's oscillations over the leader's, and the safety behind."""
    rows = {n: m["platoon"] for n, m in result["models"].items() if "platoon" in m}
    if not rows:
        return ""
    first = next(iter(rows.values()))
    lines = [
        f"\nThe string behind the recorded leader: '{first['pattern']}' (human drivers: IDM {first['driver']}); "
        "savings against the same string behind the recorded human, VT-Micro.",
        "",
        "| model | string saving | share of oracle | cars behind saving | own saving | last car distance vs baseline | "
        "speed ampl. last | accel ampl. last | min gap behind (m) | min TTC behind (s) | hardest braking behind "
        "(m/s^2) | collisions behind |",
        "|" + "---|" * 12,
    ]
    for name, b in rows.items():
        s = b["string"]["vt_micro"]
        lines.append(
            f"| {name} | {_f(s['saving_vs_baseline_pct'], 2)} % | {_f(b.get('string_saving_share_of_oracle'), 3)} | "
            f"{_f(s['behind_saving_vs_baseline_pct'], 2)} % | "
            f"{_f(s['own_saving_vs_baseline_pct'], 2)} % | {_f(b['last_car_distance_vs_baseline_pct'], 2)} % | "
            f"{_f(b['speed_amplification_last'], 3)} | {_f(b['accel_amplification_last'], 3)} | "
            f"{_f(b['gap_min_behind'], 2)} | {_f(b['ttc_min_behind'], 2)} | {_f(b['accel_min_behind'], 2)} | "
            f"{b['collisions_behind']} |"
        )
    missing = result.get("platoon", {}).get("rows_without_string") or []
    if missing:
        lines += [
            "",
            f"No string for {', '.join(missing)}: a replayed plan cannot drive a car behind another car of the string.",
        ]
    others = [n for n in first["string"] if n != "vt_micro"]
    if others:
        lines += [
            "",
            "String saving vs its baseline under each fuel model (cars behind in brackets):",
            "",
            "| model | " + " | ".join(LABELS.get(n, n) for n in others) + " |",
            "|" + "---|" * (len(others) + 1),
        ]
        for name, b in rows.items():
            cells = [
                f"{_f(b['string'][n]['saving_vs_baseline_pct'], 2)} % "
                f"({_f(b['string'][n]['behind_saving_vs_baseline_pct'], 2)} %)"
                for n in others
            ]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
