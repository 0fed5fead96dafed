"""python -m eco_torchrl.oracle [data=ngsim] [split=test] [every=k] [oracle.solver=ipopt|torch] [oracle.gap_rule=safety|headway]
[platoon.pattern='av human*5'] ...

With drivers behind the controlled car (``platoon.pattern='av human*<k>'``), the string's oracle: the
controlled car's plan minimising the fuel of the whole string (``casadi_solver.solve_event`` with the drivers in its NLP),
beside the car-alone optimum it starts from (row ``oracle_alone``).

Writes ``hydra.run.dir`` (default outputs/oracle/<time>/): oracle_trajectories.pt (read by
``evaluate.py oracle=<run dir>``), metrics.json (human, IDM and oracle rows; the ``oracle`` block:
convergence, iterations, checks), table.md, timing.json and events/ (per-event IPOPT results; the same
run dir resumes with ``hydra.run.dir=<run dir>``).
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from ..control.oracle import trajectories as tj
from ..control.oracle.problem import (
    Behind,
    Rules,
    check_trajectories,
    end_distance,
    human_distance,
    non_monotone_region,
)
from ..control.oracle.solve import (
    HARD,
    compare_solvers,
    event_fuel_ml,
    say,
    solve,
    summarize_checks,
)
from ..data import build_splits
from ..env.rollout import model_trajectories
from ..env.safety import filter_params
from ..evaluation.platoon import add_platoon, string_cars, string_key
from ..evaluation.results import evaluate_trajectories, markdown_table, write_outputs
from ..evaluation.trajectories import row_distances
from ..physics.platoon import humans_behind
from .calibrate import platoon_driver
from .common import EXIT_INTERRUPTED, every_kth, fail, reported, run_dir, typed
from .config import CONF_DIR
from .evaluate import model_drives


def run(raw: DictConfig, out: Path, log=say) -> dict:
    """Solve, replay through the env, check, write the run dir ``out``. ``raw``: the composed config."""
    cfg = typed(raw)
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    p = cfg.oracle
    with reported():
        splits = build_splits(cfg.data)
        es, subset = every_kth(splits.get(cfg.split), cfg.split, cfg.every)
    with reported("platoon.pattern"):  # the string's oracle: 'av human*<k>'
        k = humans_behind(cfg.platoon.pattern)
    behind = None
    if k:
        if p.solver != "ipopt":
            fail(
                "oracle.solver: the string's oracle (platoon.pattern with drivers behind) is solved by ipopt only; "
                "the torch solver drives the car alone"
            )
        behind = Behind(k, platoon_driver(cfg.platoon), float(cfg.platoon.b_max))
    end_dist = None
    if p.end_target:  # the ceiling at equal distance: another run's row's end positions
        with reported("oracle.end_target"):
            end_dist = row_distances(p.end_target, p.end_row)
    rules = Rules.from_cfg(cfg.env, cfg.safety, p, behind, end_dist)
    with reported("oracle.end_target"):
        target = end_distance(es, rules)
    gap = 100.0 * float(target.sum() / human_distance(es, rules.dt).sum() - 1.0)
    capped = int((target < end_distance(es, rules, capped=False) - 1e-9).sum())  # (end_offset_pct > 0)
    log(
        f"[oracle] {splits.describe()}; solving '{subset}' ({len(es)} events, {es.n_steps} steps) with "
        f"{p.solver}, gap rule {p.gap_rule}, jerk <= {p.jerk_max} m/s^3, n_jobs {p.n_jobs}"
        + f"; end positions: {f'row {p.end_row} of {p.end_target}' if end_dist else 'the humans'}"
        + (f" {p.end_offset_pct:+g} %" if p.end_offset_pct else "")
        + (f" -{p.end_margin_m:g} m" if p.end_margin_m else "")
        + f" (distance vs the humans' {gap:+.2f} %"
        + (f"; {capped} events capped at their reach" if capped else "")
        + ")"
        + (
            f"; the string's oracle: the fuel of the car and of the {k} drivers behind it (IDM {cfg.platoon.driver})"
            if k
            else ""
        )
    )
    try:
        sol = solve(es, rules, p.solver, p.n_jobs, out / "events", log)
    except KeyboardInterrupt:
        log(
            f"\n[oracle] interrupted; the events solved so far are in {out / 'events'}: continue with "
            f"the same command and hydra.run.dir={out}"
        )
        raise SystemExit(EXIT_INTERRUPTED) from None
    traj = tj.replay(es, sol["accel"], cfg.env, cfg.reward)
    chk = check_trajectories(traj, sol["accel"], es, rules)
    fuel_ml = event_fuel_ml(traj, rules)
    safety = filter_params(cfg.safety)
    trajs = {
        name: model_trajectories(name, es, cfg.env, cfg.reward, cfg.idm, safety=safety) for name in ("human", "idm")
    }
    trajs["oracle"] = traj
    if behind is not None:  # the car-alone optimum the string's NLP started from, beside it
        trajs["oracle_alone"] = tj.replay(es, sol["accel_alone"], cfg.env, cfg.reward)
    result = evaluate_trajectories(trajs, cfg.env, es, splits.data, f"{splits.split}/{subset}")
    if behind is not None:
        cars = string_cars(trajs, es, cfg.platoon, behind.driver, cfg.env, model_drives(cfg, trajs, None, safety))
        result = add_platoon(result, cars, es, cfg.platoon, cfg.env, [])
    hard_viol = torch.stack([chk[h] for h in HARD]).amax(0)
    relaxed = chk["gap_rule_m"]
    block = {
        "solver": p.solver,
        "params": asdict(p),
        "rules": {k: v for k, v in asdict(rules).items() if k not in ("p", "end_dist")},  # (end_dist: end_target)
        "n_events": len(es),
        "end_target": {
            "run": p.end_target,
            "row": p.end_row if p.end_target else "human",
            "offset_pct": p.end_offset_pct,
            "margin_m": p.end_margin_m,
            "distance_vs_human_pct": gap,
            "events_capped": capped,  # end_offset_pct > 0: moved less, at the rule's reach (problem.end_reach)
        },
        "n_converged": int(sol["converged"].sum()),
        "not_converged": [es.names[i] for i in (~sol["converged"]).nonzero().flatten().tolist()],
        "iterations_median": float(torch.tensor(sol["iterations"], dtype=torch.float64).median()),
        "iterations_max": int(max(sol["iterations"])),
        "events_relaxed": int((relaxed > 1e-3).sum()),
        "relaxed_max_m": float(relaxed.max()),
        "events_hard_violated": int((hard_viol > p.check_tol).sum()),
        "check_tol": p.check_tol,
        "checks": summarize_checks(chk, p.check_tol),
        "vt_micro_non_monotone": non_monotone_region(rules.fuel_a_min, rules.a_max),
        "per_event": [
            {
                "name": es.names[i],
                "converged": bool(sol["converged"][i]),
                "status": sol["status"][i],
                "iterations": int(sol["iterations"][i]),
                "fuel_ml": round(float(fuel_ml[i]), 4),
                "relaxed_max_m": round(float(relaxed[i]), 4),
                "hard_violation": float(hard_viol[i]),
            }
            for i in range(len(es))
        ],
    }
    if behind is not None:
        block["string"] = string_key(cfg.platoon)
        block["alone_converged"] = int(sol["alone_converged"].sum())
        lag = sol["behind_lag_m"]  # the drivers' end-position rule's relaxation (the solver's model)
        block["behind_lag_max_m"], block["events_behind_lag"] = float(lag.max()), int((lag > 1e-3).sum())
    if p.compare_events:  # (the string's oracle: its car-alone stage)
        main = sol if behind is None else {"accel": sol["accel_alone"]}
        block["solver_check"] = compare_solvers(
            es, rules.alone(), main, p.solver, min(p.compare_events, len(es)), cfg.env, log
        )
        timing_other = block["solver_check"].pop("other_solve_s")
    result["oracle"] = block
    tj.save(
        out / tj.FILE,
        names=es.names,
        data=splits.data,
        split=f"{splits.split}/{subset}",
        accel=sol["accel"],
        length=es.length,
        converged=sol["converged"],
        env_cfg=cfg.env,
        config_yaml=OmegaConf.to_yaml(raw, resolve=True),
        string=string_key(cfg.platoon),
    )
    path = write_outputs(out, result)
    timing = {"solver": p.solver, "n_jobs": p.n_jobs, "events": len(es), "solve_s": round(sol["solve_s"], 3)}
    if "events_reused" in sol:  # a resumed run: the wall time covers the new events only
        timing.update(events_reused=sol["events_reused"], sum_of_event_solve_s=round(sol["event_solve_s_sum"], 3))
    if p.compare_events:
        timing[f"{block['solver_check']['other_solver']}_on_{block['solver_check']['events']}_events_s"] = timing_other
    (out / "timing.json").write_text(json.dumps(timing, indent=2))  # timings stay out of metrics.json
    log(markdown_table(result))
    m = result["models"]["oracle"]
    log(
        f"[oracle] solved {len(es)} events in {sol['solve_s']:.1f} s ({p.solver}, n_jobs {p.n_jobs}); converged "
        f"{block['n_converged']}/{len(es)}; events with a hard violation > {p.check_tol}: "
        f"{block['events_hard_violated']}; "
        f"gap rule relaxed in {block['events_relaxed']} events (max {block['relaxed_max_m']:.3f} m)"
    )
    log(
        f"[oracle] fuel saving vs human {m['fuel_saving_vs_human_pct']:.2f} %, {m['fuel_per_km_ml']:.1f} mL/km, "
        f"distance vs human {m['distance_gap_vs_human_pct']:+.2f} %"
    )
    if behind is not None:
        for row in ("oracle", "oracle_alone", "idm"):
            b = result["models"][row]["platoon"]["string"]["vt_micro"]
            log(
                f"[oracle] {row}: the string saves {b['saving_vs_baseline_pct']:.2f} % (the cars behind "
                f"{b['behind_saving_vs_baseline_pct']:.2f} %, the car itself {b['own_saving_vs_baseline_pct']:.2f} %)"
            )
    log(f"[oracle] wrote {path}, table.md, timing.json and {out / tj.FILE}")
    return result


@hydra.main(config_path=CONF_DIR, config_name="oracle", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run(cfg, run_dir())
