"""The generalization report: a trained policy beside IDM on traffic it was not trained on.

Every controlled model drives, behind the same safety layer as IDM, the same event sets: each stress
family (``n_per_family`` scenarios at an evaluation seed, never a training one: ``params.SEED_RANGES``),
the embedded synthetic set's test split and the configured data's test events. Per set it reports the
fuel per km and its ratio to IDM's, the emergency-brake and filter-active shares, jerk (median, p95),
the hardest braking, the smallest TTC, collisions and avoidable collisions, and whether the set meets
the goals (``GOALS``). It is the ``generalization`` block of metrics.json (train.py, ``evaluate.py
generalization=true``) and of stress.json (``python -m eco_torchrl.stress``), and a table in table.md.
"""

from __future__ import annotations

import math
import time

import torch

from ..control.oracle.problem import OracleParams
from ..data import EventSet
from ..env.rollout import drive_together, split_replicas
from ..evaluation.fuel import label, per_event_energy
from ..params import GeneralizationConfig
from . import ceiling as ce
from .suite import Controller, family_events, summarise, totals

BASELINE = "idm"
STRESS_ALL = "stress (all)"
# per set, for every controlled model (the goals of a policy that generalizes: as economical as IDM, no more
# emergency braking than IDM needs, nothing avoidable)
GOALS = {
    "fuel_per_km_vs_idm": ("<=", 1.02, "fuel per km at most 2 % above IDM's"),
    "emergency_brake_frac": ("<=", "max(1.5 x IDM's, 0.001)", "emergency-brake share at most 1.5x IDM's (or 0.1 %)"),
    "avoidable_collisions": ("==", 0, "no avoidable collision"),
}
DEFINITIONS = {
    "fuel_per_km_vs_idm": "fuel per km of the model / that of IDM behind the same filter on the same events",
    "emergency_brake_vs_idm": "emergency-brake share of the model / IDM's (inf when IDM's is 0 and the model's not)",
    "emergency_brake_frac": "share of steps on which the car braked below env.a_min (only the filter can)",
    "shield_active_frac": "share of steps on which the safety filter lowered the command",
    "jerk_median": "median |jerk| of the realised accelerations (m/s^3)",
    "jerk_p95": "95th percentile of |jerk|",
    "accel_min": "the hardest braking of any step (m/s^2)",
    "ttc_min": "the smallest TTC of any closing-in state (s)",
    "meets_goals": "the set meets every goal of GOALS (IDM's own rows: null)",
    "behind_fuel_per_km_vs_idm": "with platoon.pattern: the cars behind's fuel per km behind the model / behind IDM",
    "behind_hard_brake_frac": "with platoon.pattern: share of the cars behind's steps braking below -3 m/s^2",
    "collisions_behind": "with platoon.pattern: collisions of the cars behind",
    "energy_per_km": "with generalization_suite.energy_models: per model, the fuel (g/km) or energy (MJ/km) "
    "per km over the events the model could simulate (evaluation/fuel.py energy_totals)",
    "energy_per_km_vs_idm": "per model of energy_models: energy_per_km of the model / that of IDM on the same set",
    "energy_failed_events": "per model of energy_models: events FASTSim could not simulate (left out of its per km)",
    "oracle_share": "with generalization_suite.oracle_scenarios: (F_leader - F_model) / (F_leader - F_oracle), F the "
    "VT-Micro fuel per km over the family's first oracle_scenarios scenarios (stress/ceiling.py)",
    "ceilings": "per family: the oracle (end position at least IDM's behind the filter) on its first "
    "oracle_scenarios scenarios: its fuel per km, the leader's, IDM's, IDM's share (stress/ceiling.py)",
}
ROW_KEYS = (
    "scenarios",
    "fuel_per_km_ml",
    "fuel_per_km_vs_idm",
    "emergency_brake_frac",
    "emergency_brake_vs_idm",
    "shield_active_frac",
    "jerk_median",
    "jerk_p95",
    "accel_min",
    "ttc_min",
    "collisions",
    "avoidable_collisions",
    "stalled_scenarios",
    "distance_gap_vs_leader_pct",
)


def scenario_sets(
    g: GeneralizationConfig, env_cfg, extra: dict[str, EventSet] | None = None, log=print
) -> dict[str, EventSet]:
    """The stress families of ``g`` (``g.n_per_family`` each at evaluation seed ``g.seed``), then ``extra``
    (e.g. ``synthetic test`` and the data's test events), by name."""
    sets = {name: family_events(name, g.n_per_family, g.seed, env_cfg) for name in g.families}
    sets.update(extra or {})
    log(f"[generalization] {len(sets)} sets: " + ", ".join(f"{k} ({len(v)})" for k, v in sets.items()))
    return sets


def _ratio(a, b):
    if a is None or b is None:
        return None
    if b == 0:
        return 1.0 if a == 0 else math.inf
    return a / b


STRING_KEYS = ("behind_fuel_per_km_ml", "behind_hard_brake_frac", "collisions_behind")  # with platoon.pattern


def _row(entry: dict) -> dict:
    row = {k: entry.get(k) for k in ROW_KEYS}
    if "platoon" in entry:  # the string behind the model (platoon.pattern): its fuel, hard braking, collisions
        row.update({k: entry["platoon"].get(k) for k in STRING_KEYS})
    if "energy" in entry:  # generalization_suite.energy_models: per event, until compare() reduces them
        row[ENERGY_EVENTS] = entry["energy"]
    return row


ENERGY_EVENTS = "_energy_events"  # a row's per-event energies (per_event_energy) before compare()
CEILING_EVENTS = "_ceiling_fuel"  # a row's per-event fuel on the oracle's scenarios (ceiling.fuel_events)


def first_events(traj: dict, k: int) -> dict:
    """``traj`` restricted to its first ``k`` events (every [N, ...] tensor cut to [k, ...])."""
    N = traj["length"].shape[0]
    return {key: (x[:k] if torch.is_tensor(x) and x.dim() and x.shape[0] == N else x) for key, x in traj.items()}


def pooled_energy(entries: list[dict]) -> dict:
    """The per-event energies of several sets as one set's (concatenated)."""
    cat = lambda m, k: torch.cat([e[m][k] for e in entries])  # noqa: E731
    return {
        m: {"amount": cat(m, "amount"), "km": cat(m, "km"), "ok": cat(m, "ok"), "unit": entries[0][m]["unit"]}
        for m in entries[0]
    }


def _per_km(e: dict, ok) -> float:
    km = float(e["km"][ok].sum())
    return float(e["amount"][ok].sum()) / km if km > 0 else math.nan


def energy_columns(r: dict, b: dict | None) -> dict:
    """A row's energy figures from its per-event energies ``r`` and the baseline's ``b`` on the same set:
    per model its per km over the events it could simulate, and the ratio to the baseline's over the events
    both could."""
    out = {"energy_per_km": {}, "energy_unit": {}, "energy_failed_events": {}, "energy_per_km_vs_idm": {}}
    for m, e in r.items():
        out["energy_per_km"][m] = _per_km(e, e["ok"])
        out["energy_unit"][m] = f"{e['unit']}/km"
        out["energy_failed_events"][m] = int((~e["ok"]).sum())
        if b is not None and m in b:
            both = e["ok"] & b[m]["ok"]
            out["energy_per_km_vs_idm"][m] = _ratio(_per_km(e, both), _per_km(b[m], both))
    return out


def drive(
    policy: Controller,
    sets: dict[str, EventSet],
    env_cfg,
    reward_cfg,
    safety,
    families=(),
    log=print,
    string: tuple | None = None,
    energy_models=(),
    ceiling_k: int = 0,
) -> dict[str, dict]:
    """The stress-suite entry of ``policy`` on every set, with the pooled ``stress (all)`` row of the
    sets named in ``families``; ``string``: the drivers behind it (``suite.summarise``); ``energy_models``:
    fuel and energy models whose per-km figures each row carries (``energy_per_km``); ``ceiling_k``: the
    families' rows also keep their per-event fuel on their first ``ceiling_k`` scenarios (``oracle_share``)."""
    return drive_stacked(policy, sets, env_cfg, reward_cfg, safety, families, log, string, energy_models, ceiling_k)[0]


def drive_sets(policy: Controller, sets: dict[str, EventSet], env_cfg, reward_cfg, safety):
    """(name, set, its trajectories) of every set, in the order of ``sets``, driven by ``policy`` in one env
    batch per group of similar length (``env.rollout.drive_together``)."""
    trajs = drive_together(lambda es: policy.trajectories(es, env_cfg, reward_cfg, safety), sets, policy.replicas)
    return [(n, sets[n], trajs[n]) for n in sets]


def drive_stacked(
    policy: Controller,
    sets: dict[str, EventSet],
    env_cfg,
    reward_cfg,
    safety,
    families=(),
    log=print,
    string: tuple | None = None,
    energy_models=(),
    ceiling_k: int = 0,
) -> list[dict[str, dict]]:
    """``drive`` for each of the stacked networks of ``policy`` (``Controller.replicas``: a population's
    members; one for any other), all in one env batch per set, each under its reward (``reward_cfg``: one
    config, or one per network): one rows dict per network."""
    P = policy.replicas
    rows, fams = [{} for _ in range(P)], [{} for _ in range(P)]
    t0 = time.perf_counter()
    for name, es, traj in drive_sets(policy, sets, env_cfg, reward_cfg, safety):
        for p, tp in enumerate(split_replicas(traj, P)):
            entry, _ = summarise(tp, es, env_cfg, string)
            if energy_models:
                t1 = time.perf_counter()
                entry["energy"] = per_event_energy(tp, list(energy_models), env_cfg)
                log(
                    f"[generalization] {policy.name}: {name}: {len(energy_models)} energy models, {time.perf_counter() - t1:.1f} s"
                )
            rows[p][name] = _row(entry)
            if ceiling_k and name in families:
                rows[p][name][CEILING_EVENTS] = ce.fuel_events(first_events(tp, ceiling_k), env_cfg)
            if name in families:
                fams[p][name] = entry
    for r, f in zip(rows, fams):
        if f:
            pooled = totals(f)
            if energy_models:
                pooled["energy"] = pooled_energy([e["energy"] for e in f.values()])
            r[STRESS_ALL] = _row(pooled)
            if ceiling_k:
                parts = [r[n][CEILING_EVENTS] for n in f]
                r[STRESS_ALL][CEILING_EVENTS] = {x: torch.cat([q[x] for q in parts]) for x in ("amount", "km")}
    log(
        f"[generalization] {policy.name}{f' ({P} replicas)' if P > 1 else ''}: "
        f"{sum(len(es) for es in sets.values()) * P} events in {time.perf_counter() - t0:.1f} s"
    )
    return rows


def meets(row: dict, base: dict) -> bool:
    ok_fuel = row["fuel_per_km_vs_idm"] is not None and row["fuel_per_km_vs_idm"] <= GOALS["fuel_per_km_vs_idm"][1]
    eb, eb_idm = row["emergency_brake_frac"], base["emergency_brake_frac"]
    ok_eb = eb is None or eb <= max(1.5 * (eb_idm or 0.0), 0.001)
    return bool(ok_fuel and ok_eb and row["avoidable_collisions"] == 0)


def compare(
    rows: dict[str, dict[str, dict]], baseline: str = BASELINE, ceilings: dict | None = None
) -> dict[str, dict[str, dict]]:
    """``rows`` (model -> set -> row) with each model's ratios to ``baseline`` on the same set and its
    ``meets_goals``; with ``ceilings`` (set -> ``ceiling.ceiling_row``), each family row's ``oracle_share``."""
    base = rows[baseline]
    out = {}
    for model, by_set in rows.items():
        out[model] = {}
        for name, r in by_set.items():
            b = base[name]
            r = dict(r)
            r["fuel_per_km_vs_idm"] = _ratio(r["fuel_per_km_ml"], b["fuel_per_km_ml"])
            r["emergency_brake_vs_idm"] = _ratio(r["emergency_brake_frac"], b["emergency_brake_frac"])
            if ENERGY_EVENTS in r:
                r.update(energy_columns(r.pop(ENERGY_EVENTS), b.get(ENERGY_EVENTS)))
            if CEILING_EVENTS in r:
                fe = r.pop(CEILING_EVENTS)
                c = (ceilings or {}).get(name)
                if c is not None:
                    f_model = ce.per_km(ce.on_solved(fe, c))  # over the scenarios the oracle solved
                    r["oracle_share"] = ce.share(f_model, c["oracle_fuel_per_km_g"], c["leader_fuel_per_km_g"])
            if "behind_fuel_per_km_ml" in r:
                r["behind_fuel_per_km_vs_idm"] = _ratio(r["behind_fuel_per_km_ml"], b.get("behind_fuel_per_km_ml"))
            r["meets_goals"] = None if model == baseline else meets(r, b)
            out[model][name] = r
    return out


def member_reports(
    name: str,
    population: Controller,
    idm: Controller,
    sets: dict[str, EventSet],
    env_cfg,
    reward_cfgs: list,
    safety,
    g: GeneralizationConfig,
    log=print,
    string: tuple | None = None,
) -> list[dict]:
    """The ``generalization`` block of every member of ``population`` (a trained policy, or a population's:
    ``Controller.replicas``; each named ``name``, under its reward of ``reward_cfgs``) beside IDM on every set:
    IDM and the members are driven together, one env batch per set (``Controller.together``). A member's block is the block of
    its policy alone, to float rounding (the stacked networks' batched matmul)."""
    if len(reward_cfgs) != population.replicas:
        raise ValueError(f"member_reports: {population.replicas} reward configs expected, got {len(reward_cfgs)}")
    em, k = list(g.energy_models), int(g.oracle_scenarios)
    # IDM and the members in one env batch per set: IDM's rows first (under the first member's reward: its
    # rows are the motion's only)
    both = Controller.together(idm, population)
    rewards = [reward_cfgs[0], *reward_cfgs]
    base, *rows = drive_stacked(both, sets, env_cfg, rewards, safety, g.families, log, string, em, k)
    ceilings = family_ceilings(sets, g, idm, env_cfg, reward_cfgs[0], safety, log) if k else None
    out = [block(compare({BASELINE: base, name: r}, ceilings=ceilings), g, safety is not None) for r in rows]
    for b in out:
        if ceilings is not None:
            b["ceilings"] = ceilings
    return out


def family_ceilings(sets: dict, g: GeneralizationConfig, idm: Controller, env_cfg, reward_cfg, safety, log=print):
    """``ceiling.ceiling_row`` of each family of ``g`` (the oracle on its first ``g.oracle_scenarios``
    scenarios, solved by ``g.oracle_solver``) and of them pooled (``stress (all)``)."""
    p = OracleParams(solver=g.oracle_solver, compare_events=0)
    raw = {}
    for f in g.families:
        es = sets[f].subset(range(min(int(g.oracle_scenarios), len(sets[f]))))
        raw[f] = ce.family_ceiling(es, idm, env_cfg, reward_cfg, safety, p, log, f)
    out = {f: ce.ceiling_row(c) for f, c in raw.items()}
    out[STRESS_ALL] = ce.ceiling_row(ce.pooled(list(raw.values())))
    return out


def from_suites(results: dict[str, dict], idm_result: dict) -> dict:
    """The generalization block of stress-suite results over the same scenarios (``run_suite`` of each
    policy, by name, and of IDM): per family and pooled."""

    def rows(r):
        return {**{f: _row(e) for f, e in r["families"].items()}, STRESS_ALL: _row(r["total"])}

    g = GeneralizationConfig(
        n_per_family=idm_result["n_per_family"],
        seed=idm_result["seed"],
        families=list(idm_result["families"]),
        synthetic=False,
    )
    return block(
        compare({BASELINE: rows(idm_result), **{k: rows(r) for k, r in results.items()}}), g, idm_result["safety"]
    )


def block(rows: dict, g: GeneralizationConfig, safety: bool) -> dict:
    models = [m for m in rows if m != BASELINE]
    return {
        "seed": int(g.seed),
        "n_per_family": int(g.n_per_family),
        "families": list(g.families),
        "energy_models": list(g.energy_models),
        "safety": bool(safety),
        "baseline": BASELINE,
        "goals": {k: f"{op} {v}" for k, (op, v, _) in GOALS.items()},
        "definitions": DEFINITIONS,
        "rows": rows,
        "meets_goals": {m: all(r["meets_goals"] for r in rows[m].values()) for m in models},
    }


def _fmt(x, nd):
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "**no**"
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return f"{x:.{nd}f}" if isinstance(x, float) else str(x)


TABLE = [
    ("fuel_per_km_ml", "fuel (mL/km)", 1),
    ("fuel_per_km_vs_idm", "fuel / IDM's", 3),
    ("emergency_brake_frac", "emergency brake", 4),
    ("shield_active_frac", "filter active", 3),
    ("jerk_median", "jerk med", 3),
    ("jerk_p95", "jerk p95", 2),
    ("accel_min", "hardest brake (m/s^2)", 2),
    ("ttc_min", "TTC min (s)", 2),
    ("collisions", "collisions", 0),
    ("avoidable_collisions", "avoidable", 0),
    ("stalled_scenarios", "stalled", 0),
    ("meets_goals", "meets goals", 0),
]


STRING_TABLE = [
    ("behind_fuel_per_km_vs_idm", "fuel behind / behind IDM", 3),
    ("behind_hard_brake_frac", "hard braking behind", 4),
    ("collisions_behind", "collisions behind", 0),
]


def markdown(b: dict) -> str:
    first = next(iter(next(iter(b["rows"].values())).values()))
    table = TABLE + (STRING_TABLE if "behind_fuel_per_km_vs_idm" in first or "collisions_behind" in first else [])
    lines = [
        f"Generalization: {b['n_per_family']} scenarios per stress family at seed {b['seed']}, "
        f"safety {'on' if b['safety'] else 'off'}; goals per set: fuel per km <= 1.02x IDM's, emergency-brake "
        "share <= max(1.5x IDM's, 0.001), 0 avoidable collisions.",
        "",
        "| set | model | " + " | ".join(c[1] for c in table) + " |",
        "|" + "---|" * (len(table) + 2),
    ]
    sets = list(next(iter(b["rows"].values())))
    for s in sets:
        for model, by_set in b["rows"].items():
            r = by_set[s]
            lines.append(f"| {s} | {model} | " + " | ".join(_fmt(r.get(k), nd) for k, _, nd in table) + " |")
    if "energy_per_km" in first:
        lines += ["", *energy_markdown(b)]
    if b.get("ceilings"):
        lines += ["", *ceiling_markdown(b)]
    return "\n".join(lines) + "\n"


def ceiling_markdown(b: dict) -> list[str]:
    """The ceilings' table: per family, the oracle's fuel per km over IDM's, its distance gap to the leader,
    and each model's share of the saving from the leader's fuel to the oracle's (``oracle_share``)."""
    models = list(b["rows"])
    lines = [
        "Each family's ceiling: the oracle on its first scenarios (end position at least IDM's behind the filter), "
        "and each model's share of the saving from the leader's fuel per km to the oracle's (VT-Micro; "
        "stress/ceiling.py):",
        "",
        "| set | scenarios | within tolerance | oracle fuel / IDM's | oracle distance vs IDM (%) | "
        + " | ".join(f"{m} share" for m in models)
        + " |",
        "|" + "---|" * (len(models) + 5),
    ]
    for s, c in b["ceilings"].items():
        cells = [_fmt(b["rows"][m][s].get("oracle_share"), 3) for m in models]
        lines.append(
            f"| {s} | {c['scenarios']} | {c['within_tolerance']} | {_fmt(c['oracle_fuel_per_km_vs_idm'], 3)} | "
            f"{_fmt(c['oracle_distance_vs_idm_pct'], 2)} | " + " | ".join(cells) + " |"
        )
    return lines


def energy_markdown(b: dict) -> list[str]:
    """The energy table: per set, each model's energy per km / IDM's (generalization_suite.energy_models)."""
    first = next(iter(next(iter(b["rows"].values())).values()))
    names = list(first["energy_per_km"])
    lines = [
        "Energy per km / IDM's, per set, under each model of generalization_suite.energy_models (an energy "
        "model's energy net of the kinetic energy gained, valued at what the car recovers; the events FASTSim "
        "could not simulate for either car, counted in brackets, left out of that model's ratio):",
        "",
        "| set | model | " + " | ".join(label(n) for n in names) + " |",
        "|" + "---|" * (len(names) + 2),
    ]
    for s in next(iter(b["rows"].values())):
        for model, by_set in b["rows"].items():
            if model == b["baseline"]:
                continue
            r = by_set[s]
            cells = []
            for n in names:
                failed = r["energy_failed_events"][n] + b["rows"][b["baseline"]][s]["energy_failed_events"][n]
                cells.append(_fmt(r["energy_per_km_vs_idm"].get(n), 3) + (f" ({failed} failed)" if failed else ""))
            lines.append(f"| {s} | {model} | " + " | ".join(cells) + " |")
    return lines
