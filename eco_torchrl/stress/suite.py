"""The stress suite: scenario families through the batched env, collisions and their avoidability,
``stress.json`` / ``table.md``.  The CLI is ``python -m eco_torchrl.stress`` (``apps/stress.py``)."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ..data import EventSet
from ..data.loaders import save_events
from ..data.scenarios import FAMILIES, build_events, sample
from ..env import idm_policy
from ..env.rollout import ReplicaPolicies, classify, metrics_of, model_trajectories, one_batch
from ..evaluation.platoon import drive_string, string_entry
from ..params import EnvConfig
from ..physics import IDMParams, ttc
from ..physics.metrics import step_masks
from ..physics.observation import ObsSpec, observation
from ..physics.platoon import humans_behind, parse_pattern
from ..rl.policy import load_policies

DEFINITIONS = {
    "collision": "an event whose simulated gap went below 0 (the episode ends there)",
    "avoidable_collision": (
        "a collision at step k is avoidable when a follower that brakes at env.a_emergency on every step "
        "(speed floor 0), from the model's own state at t0 = the last lead jump (cut-in/out) at or before k, "
        "else the event start, keeps gap >= 0 to the event's end against the same lead"
    ),
    "collisions_at_cut_in": (
        "collisions on the very step of a cut-in: the merging car lands at or behind "
        "the follower's front (unavoidable by construction)"
    ),
    "gap_min": "smallest gap over all recorded states (m; negative: a collision)",
    "ttc_min": "smallest TTC = -gap/rel over the closing-in states with gap >= 0 (s)",
    "shield_active_frac": "share of steps on which the safety filter lowered the command (null: no safety layer)",
    "emergency_brake_frac": "share of steps braked below env.a_min by the filter (null: no safety layer)",
    "fuel_per_km_ml": "VT-Micro fuel over the follower's distance, all steps of the family (mL/km)",
    "jerk_median": "median |a_t - a_{t-1}| / dt over every step, of the realised accelerations (m/s^3)",
    "jerk_p95": "95th percentile of the same (m/s^3)",
    "accel_min": "the hardest braking: the lowest realised acceleration of any step (m/s^2)",
    "stall_frac": (
        "share of the recorded states that are stall states: follower below 0.5 m/s while the leader "
        "moves (>= 1 m/s) and the gap exceeds the safety rule's by more than 10 m (physics/metrics.py)"
    ),
    "stalled_scenarios": (
        "scenarios with a stall lasting at least 5 s: a car that stops in a free lane; never "
        "unavoidable, every one counts against the model like an avoidable collision"
    ),
    "stall_longest_s": "the longest single stall (s)",
    "distance_gap_vs_leader_pct": "100 (follower distance / leader distance - 1): the distance lost to the leader",
    "pull_away_probe": (
        "the model's own command (no filter, deterministic) at fixed states behind a leader that "
        "drives away (v m/s, gap m, rel m/s): it should accelerate"
    ),
}


# ------------------------------------------------------------------ controllers
@dataclass
class Controller:
    """The controller that drives the follower in the stress suite and the generalization report: ``idm``
    or a trained ``checkpoint`` (its ``policy``: the TensorDict module that maps observations to actions)."""

    name: str
    idm: Optional[IDMParams] = None
    policy: object = None  # a trained policy (rl.policy.load_policy)
    checkpoint: Optional[str] = None

    @classmethod
    def of_checkpoint(cls, path) -> "Controller":
        """The trained policy in ``path`` (a run dir or a .pt file; ``TrainingError`` on a bad one)."""
        return cls.of_checkpoints([path])

    @classmethod
    def of_checkpoints(cls, paths: list) -> "Controller":
        """The trained policies in ``paths`` as one population's (``rl.policy.load_policies``): each
        drives every event, all in one env batch."""
        policy, _ = load_policies(paths)
        return cls("checkpoint", policy=policy, checkpoint=", ".join(map(str, paths)))

    @classmethod
    def together(cls, *controllers: "Controller") -> "Controller":
        """``controllers`` in one env batch (``env.rollout.ReplicaPolicies``): each drives its replicas (an
        IDM one, a population's P), in order, so ``drive_stacked`` of it gives their rows in that order."""
        parts = [
            (c.policy if c.policy is not None else idm_policy(c.idm or IDMParams(), key="state"), c.replicas)
            for c in controllers
        ]
        return cls(" + ".join(c.name for c in controllers), policy=ReplicaPolicies(parts))

    @property
    def replicas(self) -> int:
        """How many stacked networks this one drives at once (a population's, ``rl.policy.load_policies``)."""
        return int(getattr(self.policy, "replicas", 1))

    def trajectories(self, es: EventSet, env_cfg, reward_cfg, safety) -> dict[str, torch.Tensor]:
        """Every event of ``es`` once, in one env batch (``safety``: SafetyParams or None); a population's
        policy: once per member, R x N rows replica-major, each under its reward (``reward_cfg``: one
        config, or one per member)."""
        return model_trajectories(
            self.name,
            es,
            one_batch(env_cfg, len(es)),
            reward_cfg,
            self.idm,
            safety=safety,
            policy=self.policy,
        )

    @torch.no_grad()
    def command(self, states: torch.Tensor) -> torch.Tensor:
        """The model's own command (no safety filter) at raw states [K, 3] = (v, gap, rel), deterministic,
        in a steady context: no acceleration over the last step, a leader that held its speed (and will)."""
        module = self.policy if self.policy is not None else idm_policy(self.idm or IDMParams())
        s = states.float()
        spec = getattr(module, "obs_spec", ObsSpec())
        lead = (s[:, 0] + s[:, 2])[:, None].expand(-1, spec.history + 1)
        preview = lead[:, :1].expand(-1, len(spec.preview_steps(EnvConfig.dt)))
        obs = observation(spec, s[:, 0], s[:, 1], s[:, 2], torch.zeros_like(s[:, 0]), lead, EnvConfig.dt, preview)
        td = TensorDict({"observation": obs, "state": s}, [states.shape[0]])
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return module(td).get("action").reshape(-1)


# the pull-away probe: (v, gap, rel) states behind a leader that drives away; a follower that does not
# accelerate here stalls (a policy trained without the catch-up term braked in the first three: docs/catch_up.md)
PROBE_STATES = (
    (0.0, 60.0, 15.0),
    (10.0, 60.0, 5.0),
    (20.0, 150.0, 5.0),
    (0.0, 20.0, 5.0),
    (0.0, 200.0, 25.0),
    (5.0, 100.0, 0.0),
)


def probe(policy: Controller) -> list[dict]:
    """The model's command at each of ``PROBE_STATES``."""
    a = policy.command(torch.tensor(PROBE_STATES, dtype=torch.float32))
    return [{"v": v, "gap": g, "rel": r, "accel": float(x)} for (v, g, r), x in zip(PROBE_STATES, a.tolist())]


# ------------------------------------------------------------------ per-family summary
def summarise(traj: dict, es: EventSet, env_cfg, string: tuple | None = None) -> tuple[dict, dict]:
    """(the family's stress.json entry, the per-scenario classification). ``string``: (PlatoonParams, the
    drivers' IDMParams) of a string behind the model: the entry's ``platoon`` block (``evaluation/platoon.py``)."""
    cls = classify(traj, es, env_cfg)
    m = metrics_of(traj, env_cfg)
    state_m, step_m, _ = step_masks(traj["length"], traj["v"].shape[1])
    g, r = traj["gap"][state_m].double(), traj["rel"][state_m].double()
    closing = (r < 0) & (g >= 0)
    ttc_min = float(ttc(g[closing], r[closing]).min()) if bool(closing.any()) else math.inf

    def frac(key):
        return float(traj[key][step_m].double().mean()) if key in traj else None

    n_col, n_av = int(cls["collided"].sum()), int(cls["avoidable"].sum())
    k = cls["step"].clamp_min(0)
    at_jump = cls["collided"] & (es.td["lead_jump"].gather(1, k[:, None]).squeeze(1) < 0)
    entry = {
        "scenarios": len(es),
        "steps": m["n_steps"],
        "collisions": n_col,
        "avoidable_collisions": n_av,
        "unavoidable_collisions": n_col - n_av,
        "collisions_at_cut_in": int(at_jump.sum()),
        "gap_min": m["gap_min"],
        "ttc_min": ttc_min,
        "shield_active_frac": frac("shield_active"),
        "emergency_brake_frac": frac("emergency_brake"),
        "fuel_per_km_ml": m["fuel_per_km_ml"],
        "fuel_mean": m["fuel_mean"],
        "distance_km": m["distance_km"],
        "headway_median": m["headway_median"],
        "jerk_median": m["jerk_median"],
        "jerk_p95": m["jerk_p95"],
        "accel_min": m["accel_min"],
        "stall_frac": m["stall_frac"],
        "stalled_scenarios": m["stalled_events"],
        "stall_longest_s": m["stall_longest_s"],
        "distance_gap_vs_leader_pct": m["distance_gap_vs_leader_pct"],
        "distance_lead_km": m["distance_lead_km"],
    }
    av = cls["avoidable"].nonzero().squeeze(-1).tolist()
    entry["avoidable_examples"] = [
        {
            "scenario": es.names[i],
            "step": int(cls["step"][i]),
            "t0": int(cls["t0"][i]),
            "brake_gap_min": float(cls["brake_gap_min"][i]),
        }
        for i in av[:5]
    ]
    stalled = m["_per_event"]["stalled"].nonzero().squeeze(-1).tolist()
    entry["stalled_examples"] = [es.names[i] for i in stalled[:5]]
    cls["stalled"] = m["_per_event"]["stalled"]
    if string is not None and humans_behind(string[0].pattern):
        cars = drive_string(parse_pattern(string[0].pattern), es, string[0], string[1], env_cfg, first=traj)
        entry["platoon"] = string_entry(cars, es, env_cfg)
    return entry, cls


# ------------------------------------------------------------------ the run
def family_seed(seed: int, name: str) -> list[int]:
    return [int(seed), list(FAMILIES).index(name)]


def _fmt(x, nd=2):
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return f"{x:.{nd}f}" if isinstance(x, float) else str(x)


TABLE = [
    ("scenarios", "scenarios", 0),
    ("collisions", "collisions", 0),
    ("avoidable_collisions", "avoidable", 0),
    ("collisions_at_cut_in", "at the cut-in step", 0),
    ("gap_min", "gap min (m)", 2),
    ("ttc_min", "TTC min (s)", 2),
    ("shield_active_frac", "shield active", 4),
    ("emergency_brake_frac", "emergency brake", 4),
    ("fuel_per_km_ml", "fuel (mL/km)", 1),
    ("stalled_scenarios", "stalled", 0),
    ("stall_frac", "stall share", 4),
    ("distance_gap_vs_leader_pct", "distance vs leader (%)", 2),
]


STRING_TABLE = [
    ("collisions_behind", "collisions behind", 0),
    ("behind_fuel_per_km_ml", "fuel behind (mL/km)", 1),
    ("behind_hard_brake_frac", "hard braking behind (< -3 m/s^2)", 4),
    ("speed_amplification_last", "speed ampl. last", 3),
    ("accel_amplification_last", "accel ampl. last", 3),
    ("gap_min_behind", "gap min behind (m)", 2),
    ("ttc_min_behind", "TTC min behind (s)", 2),
    ("accel_min_behind", "hardest braking behind (m/s^2)", 2),
]


def markdown_table(result: dict) -> str:
    lines = [
        f"Stress suite: policy {result['policy']}, safety {'on' if result['safety'] else 'off'}, "
        f"seed {result['seed']}, {result['total']['scenarios']} scenarios.",
        "",
        "| family | " + " | ".join(c[1] for c in TABLE) + " |",
        "|" + "---|" * (len(TABLE) + 1),
    ]
    rows = list(result["families"].items()) + [("**total**", result["total"])]
    for name, m in rows:
        lines.append(f"| {name} | " + " | ".join(_fmt(m.get(k), nd) for k, _, nd in TABLE) + " |")
    strings = [(name, m["platoon"]) for name, m in rows if "platoon" in m]
    if strings:
        lines += [
            "",
            f"The string behind the model: {strings[0][1]['humans_behind']} human drivers "
            f"('{result.get('platoon', {}).get('pattern', '')}', IDM {result.get('platoon', {}).get('driver', '')}).",
            "",
            "| family | " + " | ".join(c[1] for c in STRING_TABLE) + " |",
            "|" + "---|" * (len(STRING_TABLE) + 1),
        ]
        for name, b in strings:
            lines.append(f"| {name} | " + " | ".join(_fmt(b.get(k), nd) for k, _, nd in STRING_TABLE) + " |")
    return "\n".join(lines) + "\n"


def totals(fams: dict) -> dict:
    t = {
        k: sum(f[k] for f in fams.values())
        for k in (
            "scenarios",
            "collisions",
            "avoidable_collisions",
            "unavoidable_collisions",
            "collisions_at_cut_in",
            "steps",
            "stalled_scenarios",
        )
    }
    t["stall_frac"] = sum(f["stall_frac"] * f["steps"] for f in fams.values()) / max(1, t["steps"])
    t["stall_longest_s"] = max((f["stall_longest_s"] for f in fams.values()), default=0.0)
    lead = sum(f["distance_lead_km"] for f in fams.values())
    t["gap_min"] = min((f["gap_min"] for f in fams.values()), default=math.inf)
    t["ttc_min"] = min((f["ttc_min"] for f in fams.values()), default=math.inf)
    dist = sum(f["distance_km"] for f in fams.values())
    fuel_ml = sum(f["fuel_per_km_ml"] * f["distance_km"] for f in fams.values() if f["distance_km"] > 0)
    t["fuel_per_km_ml"] = fuel_ml / dist if dist > 0 else math.nan
    t["distance_km"], t["distance_lead_km"] = dist, lead
    t["distance_gap_vs_leader_pct"] = 100.0 * (dist / lead - 1.0) if lead > 0 else math.nan
    for k in ("shield_active_frac", "emergency_brake_frac"):
        vals = [(f[k], f["steps"] - f["scenarios"]) for f in fams.values()]
        t[k] = (
            None if any(v is None for v, _ in vals) else sum(v * w for v, w in vals) / max(1, sum(w for _, w in vals))
        )
    strings = [f["platoon"] for f in fams.values() if "platoon" in f]
    if strings and len(strings) == len(fams):  # the string behind, pooled over the families
        w = [f["steps"] - f["scenarios"] for f in fams.values()]
        km = sum(x["behind_distance_km"] for x in strings)
        t["platoon"] = {
            "humans_behind": strings[0]["humans_behind"],
            "behind_distance_km": km,
            "behind_fuel_per_km_ml": sum(
                x["behind_fuel_per_km_ml"] * x["behind_distance_km"] for x in strings if x["behind_distance_km"] > 0
            )
            / km
            if km > 0
            else math.nan,
            "collisions_behind": sum(s["collisions_behind"] for s in strings),
            "behind_hard_brake_frac": sum(s["behind_hard_brake_frac"] * x for s, x in zip(strings, w)) / max(1, sum(w)),
            **{k: min(s[k] for s in strings) for k in ("gap_min_behind", "ttc_min_behind", "accel_min_behind")},
        }
    return t


def header(cfg, policy: Controller, safety) -> dict:
    return {
        "policy": policy.name,
        "checkpoint": policy.checkpoint,
        "safety": safety is not None,
        "safety_params": dataclasses.asdict(safety) if safety is not None else None,
        "seed": int(cfg.seed),
        "n_per_family": int(cfg.n_per_family),
        "definitions": DEFINITIONS,
    }


def write_result(out: Path, result: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps(result, indent=2, allow_nan=True)
    for name in ("stress.json", "metrics.json"):
        tmp = out / (name + ".tmp")
        tmp.write_text(text)
        tmp.replace(out / name)


def family_events(name: str, n: int, seed: int, env_cfg) -> EventSet:
    """``n`` scenarios of family ``name`` at suite seed ``seed`` (seeded ``[seed, family index]``)."""
    fam = FAMILIES[name]
    s = family_seed(seed, name)
    return build_events(fam, sample(fam, int(n), s), float(env_cfg.dt), float(env_cfg.a_emergency), s + [1])


def run_suite(cfg, policy: Controller, safety, out: Path, log=print, string: tuple | None = None) -> dict:
    """Every configured family, ``cfg.n_per_family`` random scenarios each, one env batch per family.
    ``stress.json`` is rewritten after each family (``complete`` false until the last). ``string``:
    (PlatoonParams, the drivers' IDMParams): the cars behind the model in every family (``summarise``)."""
    result = header(cfg, policy, safety)
    if string is not None and humans_behind(string[0].pattern):
        result["platoon"] = {"pattern": string[0].pattern, "driver": string[0].driver, "b_max": string[0].b_max}
    result["pull_away_probe"] = probe(policy)
    log(
        "[stress] pull-away probe, command (m/s^2) at (v m/s, gap m, rel m/s): "
        + ", ".join(f"({p['v']:g}, {p['gap']:g}, {p['rel']:g}) {p['accel']:+.2f}" for p in result["pull_away_probe"])
    )
    result["families"] = {}
    coll_arrays, coll_names = [], []
    t_all = time.perf_counter()
    for name in cfg.families:
        t0 = time.perf_counter()
        es = family_events(name, cfg.n_per_family, cfg.seed, cfg.env)
        traj = policy.trajectories(es, cfg.env, cfg.reward, safety)
        entry, cls = summarise(traj, es, cfg.env, string)
        result["families"][name] = entry
        result["total"] = totals(result["families"])
        result["complete"] = False
        write_result(out, result)
        av = cls["avoidable"].nonzero().squeeze(-1).tolist()
        arrays = es.arrays()
        coll_arrays += [arrays[i] for i in av]
        coll_names += [es.names[i] for i in av]
        dt = time.perf_counter() - t0
        log(
            f"[stress] {name:12s} {len(es):6d} scenarios: {entry['collisions']:5d} collisions "
            f"({entry['avoidable_collisions']} avoidable), {entry['stalled_scenarios']} stalled, "
            f"gap min {entry['gap_min']:.2f} m, "
            f"{entry['fuel_per_km_ml']:.1f} mL/km  [{dt:.1f} s, {entry['steps'] / dt:,.0f} vehicle-steps/s]"
            + (
                f"; behind: {entry['platoon']['collisions_behind']} collisions, "
                f"{entry['platoon']['behind_fuel_per_km_ml']:.1f} mL/km"
                if "platoon" in entry
                else ""
            )
        )
    result["complete"] = True
    write_result(out, result)
    (out / "table.md").write_text(markdown_table(result))
    if coll_arrays:
        save_events(out / "avoidable_collisions.npz", coll_arrays, coll_names)
    dt = time.perf_counter() - t_all
    t = result["total"]
    log(
        f"[stress] total: {t['collisions']} collisions ({t['avoidable_collisions']} avoidable), "
        f"{t['stalled_scenarios']} stalled scenarios (stall share {t['stall_frac']:.4f}), "
        f"{t['fuel_per_km_ml']:.1f} mL/km, distance vs leader {t['distance_gap_vs_leader_pct']:+.2f} %"
    )
    log(
        f"[stress] {result['total']['scenarios']} scenarios in {dt:.1f} s "
        f"({result['total']['scenarios'] / dt:,.0f} scenarios/s)"
    )
    return result
