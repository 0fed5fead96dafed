"""Runs and sweeps summarised: every metrics.json under some directories (single runs or Hydra multirun
sweeps), one row per run with its command-line overrides, the runs grouped by setting (their overrides
minus ``seed=``) with mean, std and n over seeds, the job dirs with no metrics.json, summary.md and
summary.csv. The command is ``python -m eco_torchrl.report`` (``apps/report.py``)."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import statistics
from pathlib import Path

import yaml

from ..params import WALL_PARTS, AgentConfig, EnvConfig, SafetyParams, override_key
from ..physics.reward import RewardParams

KEYS = [
    ("fuel_saving_vs_human_pct", "fuel saving %"),
    ("fuel_per_km_saving_vs_human_pct", "fuel/km saving %"),
    ("distance_gap_vs_human_pct", "distance vs human %"),
    ("fuel_mean", "fuel mean mL/s"),
    ("fuel_median", "fuel med mL/s"),
    ("headway_median", "headway med s"),
    ("jerk_median", "jerk med m/s^3"),
    ("ttc_median", "TTC med s"),
    ("collisions", "collisions"),
    ("stalled_events", "stalled events"),
    ("stall_frac", "stall share"),
    ("distance_gap_vs_leader_pct", "distance vs leader %"),
]
TRAIN_KEYS = [  # from metrics.json["training"] (validation events only)
    ("val_best", "val score best"),
    ("val_final", "val score final"),
    ("val_decay", "final - best"),
    ("best_episode", "best episode"),
    ("val_stress_stalled", "val stress stalled (best)"),
    ("train_wall_s", "train wall s"),
]
STRING_KEYS = [  # from the row's platoon block (platoon.pattern; VT-Micro): the string behind the car
    ("string_saving_pct", "string saving %"),
    ("string_behind_saving_pct", "cars behind saving %"),
    ("string_last_distance_pct", "last car distance vs baseline %"),
    ("string_speed_ampl_last", "speed ampl. last"),
    ("string_share_of_oracle", "share of the oracle's string saving"),  # (where evaluate.py had oracle=<dir>)
]
REFERENCE_MODELS = ("human", "idm", "oracle", "mpc", "mpc_eco")  # + every "idm:<name>" row


def _override_list(run: Path) -> list[str]:
    f = run / ".hydra" / "overrides.yaml"
    if not f.is_file():
        return []
    lines = [ln.strip()[2:] for ln in f.read_text().splitlines() if ln.strip().startswith("- ")]
    # one word per override (a run's setting is a space-separated string): a space inside a value, e.g.
    # platoon.pattern=av human*5, is shown as "_"
    return [ln.replace("\\ ", "_").replace(" ", "_") for ln in lines if not ln.startswith("hydra.")]


def _overrides(run: Path) -> str:
    """A run's command-line overrides; for an evaluation of a trained run (``checkpoint=<run dir>``), that
    run's own overrides in place of ``checkpoint=`` (so that evaluations group by the trained setting and
    pair by its seed). A trained run's defaults that have changed since it was made join them
    (``default_drift``)."""
    out = []
    for o in _override_list(run):
        key, _, val = o.partition("=")
        trained = Path(val)
        if key == "checkpoint" and (trained / ".hydra" / "overrides.yaml").is_file():
            out += policy_overrides(trained)
        else:
            out.append(o)
    return " ".join(policy_overrides(run) if (run / "best.pt").is_file() else out)


# the config groups that make a trained policy, with their typed defaults (the default option of each,
# conf/<group>/default.yaml or ddpg.yaml, sets nothing: the dataclass is the default)
POLICY_GROUPS = {"reward": RewardParams, "agent": AgentConfig, "env": EnvConfig, "safety": SafetyParams}


def _defaults(cls) -> dict:
    fields = dataclasses.fields(cls)
    out = {f.name: f.default for f in fields if f.default is not dataclasses.MISSING}
    return out | {f.name: f.default_factory() for f in fields if f.default_factory is not dataclasses.MISSING}


def policy_overrides(run: Path) -> list[str]:
    """A trained run's setting as today's defaults see it: its overrides, plus its defaults that have changed
    since it was made (``default_drift``). (An override that set what is now the default stays: a sweep's
    ``reward.w_fuel=0,1`` keeps both labels.)"""
    return _override_list(run) + default_drift(run)


def default_drift(run: Path) -> list[str]:
    """``key=value`` for each key of a trained run's policy groups (``POLICY_GROUPS``) that none of its
    overrides set and whose value is not today's default: a default changed since the run was made (keys
    added since are absent from its config and ignored). So a run of an older default never groups with
    today's defaults, nor pairs with them under one setting: it is labelled by what it ran."""
    cfg = run_config(run) or {}
    given = {override_key(o) for o in _override_list(run)}
    out = []
    for group, cls in POLICY_GROUPS.items():
        if group in given or not isinstance(cfg.get(group), dict):  # another option of the group, chosen
            continue
        now = _defaults(cls)
        for k, v in cfg[group].items():
            key = f"{group}.{k}"
            if k in now and key not in given and not isinstance(v, dict) and v != now[k]:
                out.append(f"{key}={v}")
    return out


# seeds, and what does not change a run's policy or its test rows (fuel_models adds columns, generalization a block,
# device where it ran)
NOT_A_SETTING = ("seed", "threads", "logger", "name", "resume", "fuel_models", "generalization", "device")


def setting_of(overrides: list[str]) -> str:
    """The setting of a run: its overrides minus ``seed=`` (what varies across seeds of one setting)
    and minus the bookkeeping ones (threads, logger.*, name, resume)."""
    keep = [o for o in overrides if override_key(o).split(".")[0] not in NOT_A_SETTING]
    return " ".join(sorted(keep)) or "(defaults)"


# Student's t 0.975 quantiles for 1-30 degrees of freedom; beyond, the Cornish-Fisher expansion (within 1e-4)
_T975 = (
    12.706,
    4.303,
    3.182,
    2.776,
    2.571,
    2.447,
    2.365,
    2.306,
    2.262,
    2.228,
    2.201,
    2.179,
    2.160,
    2.145,
    2.131,
    2.120,
    2.110,
    2.101,
    2.093,
    2.086,
    2.080,
    2.074,
    2.069,
    2.064,
    2.060,
    2.056,
    2.052,
    2.048,
    2.045,
    2.042,
)


def t975(df: int) -> float:
    """The 0.975 quantile of Student's t with ``df`` degrees of freedom (a two-sided 95 % interval)."""
    if df < 1:
        return math.nan
    if df <= len(_T975):
        return _T975[df - 1]
    z = 1.959964
    return (
        z
        + (z**3 + z) / (4 * df)
        + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)
        + (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / (384 * df**3)
    )


def ci95(xs: list) -> tuple[float, float]:
    """(mean, half-width of the 95 % Student-t confidence interval of the mean) over seeds; nan for n < 2."""
    xs = [x for x in xs if math.isfinite(x)]
    if not xs:
        return math.nan, math.nan
    m = statistics.fmean(xs)
    if len(xs) < 2:
        return m, math.nan
    return m, t975(len(xs) - 1) * statistics.stdev(xs) / math.sqrt(len(xs))


def resolved(d: dict) -> bool:
    """Whether a ``paired`` difference's 95 % interval excludes 0."""
    return d["lo"] > 0 or d["hi"] < 0


def paired(a: list[dict], b: list[dict], key: str) -> dict:
    """The paired difference A - B of a metric over the seeds both settings ran (runs paired by seed):
    its mean, 95 % t-interval and the number of pairs."""
    sa = {r.get("seed"): _num(r.get(key)) for r in a if r.get("seed") is not None}
    sb = {r.get("seed"): _num(r.get(key)) for r in b if r.get("seed") is not None}
    seeds = sorted(set(sa) & set(sb))
    d = [sa[s] - sb[s] for s in seeds if math.isfinite(sa[s]) and math.isfinite(sb[s])]
    m, h = ci95(d)
    return {"mean": m, "ci95": h, "n": len(d), "lo": m - h, "hi": m + h, "seeds": seeds}


def _num(x) -> float:
    return float(x) if isinstance(x, (int, float)) and x is not None else math.nan


def seed_of(overrides: list[str]) -> int | None:
    """The ``seed=`` among a run's overrides (None without one)."""
    return next((int(o.split("=", 1)[1]) for o in overrides if o.startswith("seed=")), None)


def best_rows(training: dict) -> list[dict]:
    """The validation rows of a training block at its best.pt's episode."""
    return [v for v in training.get("validation", []) if v.get("episode") == training.get("best_episode")]


def run_config(run: Path) -> dict | None:
    """A Hydra run's resolved config (``.hydra/config.yaml``) as plain data; None without one."""
    f = Path(run) / ".hydra" / "config.yaml"
    return (yaml.safe_load(f.read_text()) or {}) if f.is_file() else None


def collect(dirs: list[Path], model: str) -> list[dict]:
    rows = []
    for d in dirs:
        for f in sorted(Path(d).rglob("metrics.json")):
            m = json.loads(f.read_text())
            if model not in m.get("models", {}):
                continue
            ov = _overrides(f.parent)
            seed = (m.get("training") or {}).get("seed")
            if seed is None:  # an evaluation of a trained run: the seed among its overrides
                seed = seed_of(ov.split())
            rows.append(
                {
                    "run": str(f.parent),
                    "overrides": ov,
                    "data": m["data"],
                    "seed": seed,
                    "n_events": m["n_events"],
                    **m["models"][model],
                    **training_stats(m.get("training"), f.parent / "timing.json"),
                    **string_columns(m["models"][model].get("platoon")),
                }
            )
    return rows


def string_columns(b: dict | None) -> dict:
    """The ``STRING_KEYS`` of a row's platoon block (none without one)."""
    if not b:
        return {}
    s = b["string"]["vt_micro"]
    return {
        "string_saving_pct": s["saving_vs_baseline_pct"],
        "string_behind_saving_pct": s["behind_saving_vs_baseline_pct"],
        "string_last_distance_pct": b["last_car_distance_vs_baseline_pct"],
        "string_speed_ampl_last": b["speed_amplification_last"],
        **(
            {"string_share_of_oracle": b["string_saving_share_of_oracle"]}
            if "string_saving_share_of_oracle" in b
            else {}
        ),
    }


def training_stats(t: dict | None, timing: Path | None = None) -> dict:
    """The learning curve in numbers: the best and the final validation score, their difference
    (late decay < 0), the episode of best.pt and the training wall time (s, the trainer's parts,
    from the run's timing.json)."""
    if not t or not t.get("validation"):
        return {}
    best, final = t.get("best_val_score"), t["validation"][-1]["score"]
    wall = json.loads(timing.read_text()) if timing is not None and timing.is_file() else t.get("wall_s")
    at_best = best_rows(t)
    return {
        "val_best": best,
        "val_final": final,
        "val_decay": None if best is None else final - best,
        "best_episode": t.get("best_episode"),
        "train_wall_s": sum(wall.get(k, 0.0) for k in WALL_PARTS) if wall else None,
        "val_stress_stalled": at_best[0].get("stress_stalled") if at_best else None,
    }


def reference_points(dirs: list[Path]) -> dict[str, list[dict]]:
    """model name -> its metrics in every run that has it (human, idm, oracle, mpc, idm:<name>)."""
    out: dict[str, list[dict]] = {}
    for d in dirs:
        for f in sorted(Path(d).rglob("metrics.json")):
            for name, m in json.loads(f.read_text()).get("models", {}).items():
                if name in REFERENCE_MODELS or name.startswith("idm:"):
                    out.setdefault(name, []).append(m)
    return out


def unfinished_jobs(dirs: list[Path]) -> list[dict]:
    """Job dirs with no metrics.json: every dir with a .hydra/ folder, and every numbered subdir of a
    multirun (it has multirun.yaml) -- a crashed, killed or still-running job, never dropped."""
    seen, out = set(), []
    for d in dirs:
        d = Path(d)
        cands = {h.parent for h in d.rglob(".hydra") if h.is_dir()}
        for mr in d.rglob("multirun.yaml"):
            cands |= {p for p in mr.parent.iterdir() if p.is_dir() and p.name.isdigit()}
        if (d / ".hydra").is_dir():
            cands.add(d)
        for job in sorted(cands):
            if job in seen or (job / "metrics.json").is_file():
                continue
            seen.add(job)
            has = [n for n in ("last.pt", "best.pt", "episodes.csv") if (job / n).exists()]
            note = f"has {', '.join(has)}" if has else "no outputs"
            if "last.pt" in has:
                note += f"; resume with resume={job}"
            out.append({"run": str(job), "overrides": _overrides(job), "status": "FAILED/UNFINISHED", "note": note})
    return out


def group(rows: list[dict]) -> list[dict]:
    """Rows grouped by setting: mean, std (0 for one run) and n of every KEYS metric over seeds."""
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(setting_of(r["overrides"].split()), []).append(r)
    out = []
    for s, rs in by.items():
        g = {"setting": s, "n": len(rs)}
        for k, _ in KEYS + TRAIN_KEYS + STRING_KEYS:
            # absent for baseline-only runs (TRAIN_KEYS), runs without a string (STRING_KEYS) and in runs from
            # before a metric existed (stalls)
            xs = [x for x in (_num(r.get(k)) for r in rs) if math.isfinite(x)] or [math.nan]
            g[f"{k}_mean"], g[f"{k}_ci95"] = ci95(xs)
            g[f"{k}_std"] = statistics.stdev(xs) if len(xs) > 1 else 0.0
        g["rows"] = rs
        out.append(g)
    return out


def render(rows: list[dict], model: str) -> str:
    head = "| run | overrides | " + " | ".join(k[1] for k in KEYS) + " |"
    out = [f"{len(rows)} runs, model `{model}`", "", head, "|" + "---|" * (len(KEYS) + 2)]
    for r in rows:
        out.append(
            f"| {Path(r['run']).name} | {r['overrides']} | "
            + " | ".join(f"{_num(r.get(k)):.3f}" for k, _ in KEYS)
            + " |"
        )
    if len(rows) > 1:

        def stat(fn, k):  # over the runs that have the metric (runs from before it existed lack it)
            xs = [x for x in (_num(r.get(k)) for r in rows) if math.isfinite(x)]
            return fn(xs) if len(xs) > (1 if fn is statistics.stdev else 0) else math.nan

        for name, fn in (("mean", statistics.mean), ("std", statistics.stdev), ("min", min), ("max", max)):
            out.append(f"| **{name}** | | " + " | ".join(f"{stat(fn, k):.3f}" for k, _ in KEYS) + " |")
    return "\n".join(out) + "\n"


def render_groups(groups: list[dict], refs: dict[str, list[dict]], failed: list[dict], model: str) -> str:
    head = "| setting | n | " + " | ".join(k[1] for k in KEYS) + " |"
    out = [
        f"## By setting (model `{model}`; mean ± half-width of its 95 % Student-t confidence interval over "
        f"seeds, n runs; n = 1: no interval)",
        "",
        head,
        "|" + "---|" * (len(KEYS) + 2),
    ]
    for i, g in enumerate(groups):
        out.append(
            f"| S{i + 1}: {g['setting']} | {g['n']} | "
            + " | ".join(_pm(g[k + "_mean"], g[k + "_ci95"]) for k, _ in KEYS)
            + " |"
        )
    strings = [(k, label) for k, label in STRING_KEYS if any(math.isfinite(g[k + "_mean"]) for g in groups)]
    if strings:  # evaluations with a string behind the car (platoon.pattern)
        out += [
            "",
            f"## The string behind the car, by setting (model `{model}`; mean ± half-width of the 95 % interval)",
            "",
            "| setting | n | " + " | ".join(label for _, label in strings) + " |",
            "|" + "---|" * (len(strings) + 2),
        ]
        for i, g in enumerate(groups):
            out.append(
                f"| S{i + 1} | {g['n']} | " + " | ".join(_pm(g[k + "_mean"], g[k + "_ci95"]) for k, _ in strings) + " |"
            )
    if any(math.isfinite(g["val_best_mean"]) for g in groups):
        out += [
            "",
            "## Training, by setting (validation events; mean ± std over seeds)",
            "",
            "| setting | n | " + " | ".join(k[1] for k in TRAIN_KEYS) + " |",
            "|" + "---|" * (len(TRAIN_KEYS) + 2),
        ]
        for i, g in enumerate(groups):
            out.append(
                f"| S{i + 1} | {g['n']} | "
                + " | ".join(
                    f"{g[k + '_mean']:.4f} ± {g[k + '_std']:.4f}"
                    if k.startswith("val")
                    else f"{g[k + '_mean']:.0f} ± {g[k + '_std']:.0f}"
                    for k, _ in TRAIN_KEYS
                )
                + " |"
            )
    if refs:
        out += [
            "",
            "## Reference rows (mean ± std over the runs that have them)",
            "",
            "| model | n | " + " | ".join(k[1] for k in KEYS) + " |",
            "|" + "---|" * (len(KEYS) + 2),
        ]
        for name, ms in refs.items():
            gs = group([{"overrides": "", **m} for m in ms])[0]
            out.append(
                f"| {name} | {gs['n']} | "
                + " | ".join(f"{gs[k + '_mean']:.3f} ± {gs[k + '_std']:.3f}" for k, _ in KEYS)
                + " |"
            )
    if failed:
        out += [
            "",
            f"## FAILED/UNFINISHED jobs ({len(failed)}: no metrics.json)",
            "",
            "| run | overrides | note |",
            "|---|---|---|",
        ]
        out += [f"| {f['run']} | {f['overrides']} | {f['note']} |" for f in failed]
    return "\n".join(out) + "\n"


def _pm(m: float, h: float) -> str:
    return f"{m:.3f}" if not math.isfinite(h) else f"{m:.3f} ± {h:.3f}"


def find_setting(groups: list[dict], name: str) -> dict:
    """A setting by its label in the table (``S3``), its overrides, or overrides only it has
    (``reward.w_fuel=2``)."""
    if name.upper().startswith("S") and name[1:].isdigit() and 1 <= int(name[1:]) <= len(groups):
        return groups[int(name[1:]) - 1]
    for g in groups:
        if sorted(g["setting"].split()) == sorted(name.split()):
            return g
    hits = [g for g in groups if set(name.split()) <= set(g["setting"].split())]
    if len(hits) == 1:
        return hits[0]
    raise KeyError(name)


def render_compare(a: dict, b: dict, model: str) -> str:
    """The paired comparison of two settings: per metric, the mean of A - B over the seeds both ran, with
    its 95 % Student-t interval (the interval excludes 0: the difference is resolved at that level)."""
    out = [
        f"## Paired comparison (model `{model}`): A = {a['setting']}, B = {b['setting']}",
        "",
        "Runs paired by seed; A - B per seed, its mean and the 95 % Student-t confidence interval over the pairs.",
        "",
        "| metric | n pairs | A - B | 95 % CI | resolved |",
        "|---|---|---|---|---|",
    ]
    for k, label in KEYS:
        d = paired(a["rows"], b["rows"], k)
        ok = "" if not math.isfinite(d["ci95"]) else ("yes" if resolved(d) else "no")
        ci = "" if not math.isfinite(d["ci95"]) else f"[{d['lo']:.3f}, {d['hi']:.3f}]"
        out.append(f"| {label} | {d['n']} | {d['mean']:.3f} | {ci} | {ok} |")
    return "\n".join(out) + "\n"


AGAINST_KEYS = [
    "fuel_saving_vs_human_pct",
    "fuel_per_km_saving_vs_human_pct",
    "distance_gap_vs_human_pct",
    "headway_median",
    "jerk_median",
    "ttc_median",
]


def render_against(groups: list[dict], base: dict, model: str, keys=AGAINST_KEYS) -> str:
    """Every other setting paired by seed against ``base`` (an ablation against its default): per setting
    and metric, the mean of setting - base over the seeds both ran and its 95 % Student-t interval; a
    difference whose interval excludes 0 is marked ``*`` (resolved). ``n pairs``: those of the first metric
    (a metric with fewer finite pairs says its own n)."""
    labels = dict(KEYS + STRING_KEYS)
    out = [
        f"## Paired against {base['setting'] or '(no overrides)'} (model `{model}`)",
        "",
        "Setting - base per seed, the mean over the seeds both ran and its 95 % Student-t interval; "
        "`*`: the interval excludes 0.",
        "",
        "| setting | n pairs | " + " | ".join(labels[k] for k in keys) + " |",
        "|" + "---|" * (len(keys) + 2),
    ]
    for i, g in enumerate(groups):
        if g is base:
            continue
        ds = [paired(g["rows"], base["rows"], k) for k in keys]
        n = ds[0]["n"]
        cells = []
        for d in ds:
            own = "" if d["n"] == n else f" (n {d['n']})"
            if not math.isfinite(d["ci95"]):
                cells.append(f"{d['mean']:+.3f}{own}" if math.isfinite(d["mean"]) else "-")
            else:
                cells.append(f"{d['mean']:+.3f}{'*' if resolved(d) else ''} [{d['lo']:.3f}, {d['hi']:.3f}]{own}")
        out.append(f"| S{i + 1} {g['setting']} | {n} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def write_csv(path: Path, groups: list[dict], refs: dict[str, list[dict]], failed: list[dict]) -> None:
    cols = ["setting", "kind", "status", "n", "run"] + [
        f"{k}_{s}" for k, _ in KEYS + TRAIN_KEYS for s in ("mean", "std", "ci95")
    ]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for g in groups:
            w.writerow({**g, "kind": "setting", "status": "ok"})
        for name, ms in refs.items():
            w.writerow(
                {**group([{"overrides": "", **m} for m in ms])[0], "setting": name, "kind": "reference", "status": "ok"}
            )
        for fj in failed:
            w.writerow(
                {
                    "setting": setting_of(fj["overrides"].split()),
                    "kind": "job",
                    "status": fj["status"],
                    "n": 0,
                    "run": fj["run"],
                }
            )


def generalization_groups(dirs: list[Path], model: str = "ecofollower") -> dict[str, dict[str, dict]]:
    """setting -> set -> the generalization rows of ``model`` over that setting's runs (metrics.json's
    ``generalization`` block, stress/generalization.py; a stress run's block with several policies,
    ``compare=[...]``, groups them by their run dir's parent): the mean and std over runs of its fuel per km
    relative to IDM's and of its emergency-brake share, IDM's share, the avoidable collisions summed and
    the number of runs that meet the set's goals, ``n`` runs."""
    by: dict[str, list[tuple[dict, str]]] = {}
    for d in dirs:
        for f in sorted(Path(d).rglob("metrics.json")):
            g = json.loads(f.read_text()).get("generalization")
            for name in (g or {}).get("rows", {}):
                if name == g["baseline"]:
                    continue
                # a run's own policy: the run's setting; a stress comparison's (``compare=[...]``, named
                # <variant>/<seed>): its variant
                setting = setting_of(_override_list(f.parent)) if name == model else name.rsplit("/", 1)[0]
                by.setdefault(setting, []).append((g, name))
    out = {}
    for setting, blocks in by.items():
        sets = list(blocks[0][0]["rows"][blocks[0][1]])
        out[setting] = {}
        for s in sets:
            rows = [b["rows"][m][s] for b, m in blocks if s in b["rows"][m]]
            idm = [b["rows"][b["baseline"]][s] for b, m in blocks if s in b["rows"][m]]
            ratio = [_num(r["fuel_per_km_vs_idm"]) for r in rows]
            eb = [_num(r["emergency_brake_frac"]) for r in rows]
            out[setting][s] = {
                "n": len(rows),
                "fuel_vs_idm_mean": statistics.fmean(ratio),
                "fuel_vs_idm_std": statistics.stdev(ratio) if len(ratio) > 1 else 0.0,
                "emergency_mean": statistics.fmean(eb),
                "emergency_idm": statistics.fmean(_num(r["emergency_brake_frac"]) for r in idm),
                "avoidable": sum(int(r["avoidable_collisions"] or 0) for r in rows),
                "meets_goals": sum(bool(r["meets_goals"]) for r in rows),
            }
    return out


def render_generalization(groups: dict[str, dict[str, dict]]) -> str:
    if not groups:
        return ""
    lines = [
        "## Generalization (the policy against IDM behind the same filter, per set; mean +- std over runs)",
        "",
        "| setting | set | n | fuel / IDM's | emergency brake | IDM's | avoidable | runs meeting the goals |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for setting, sets in groups.items():
        for s, r in sets.items():
            lines.append(
                f"| {setting} | {s} | {r['n']} | {r['fuel_vs_idm_mean']:.3f} +- {r['fuel_vs_idm_std']:.3f} | "
                f"{r['emergency_mean']:.4f} | {r['emergency_idm']:.4f} | {r['avoidable']} | "
                f"{r['meets_goals']}/{r['n']} |"
            )
    return "\n".join(lines) + "\n"
