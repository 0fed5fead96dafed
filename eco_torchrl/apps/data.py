"""python -m eco_torchrl.data stats [hydra overrides, e.g. data=ngsim] [split=all]
python -m eco_torchrl.data extract <ngsim.csv> [<out.npz>] [--min-duration 15] [--v-min 5] [--rel-max 2.5]
python -m eco_torchrl.data convert <events.npy|.mat> <out.npz>
python -m eco_torchrl.data compare [hydra overrides, default data=synthetic]
python -m eco_torchrl.data fit-synthetic [--generations 25] [--population 12] [--runs 120] [--seed 0] [--out DIR]

``stats`` prints the dataset statistics the paper quotes (medians over all
time steps of lead speed, follower speed and gap) for every split, and the
maximum-likelihood lognormal fit of the human time headways (the reward's
headway_mu / headway_sigma); with ``split=all``, one row for every event.

``extract`` and ``convert`` write the pickle-free ``.npz`` event format
(``eco_torchrl.data.loaders``; ``extract`` defaults to ``<csv stem>.npz`` in the
current directory), which ``data=files`` reads without pickle.

``compare`` prints, for speed, lead speed, gap, time headway, relative speed, acceleration
and jerk, the two-sample Kolmogorov-Smirnov statistic and the Wasserstein-1 distance of the
configured events (all splits) against the real *training* events (data=ngsim, split paper,
from $ECO_TORCHRL_DATA), beside the same distances of the real test events, the reference
for how far two real samples are apart. It needs the real data: without it, it says so and
exits 2.

``fit-synthetic`` fits the synthetic generator's parameters (``data.synthetic.SynthParams``)
to the real training events by CMA-ES over the summed KS statistics; it prints the fitted
values (paste them as SynthParams' defaults) and the distances before and after, and writes
``metrics.json`` to ``outputs/fit_synthetic/<time>/`` (or --out).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from ..data.events import DataError, EventSet
from ..data.extract import extract_csv
from ..data.loaders import load_files, save_events
from ..data.splits import build_splits, load_all
from ..data.synthetic import (
    HAND_START,
    QUANTITIES,
    SynthParams,
    distances,
    distributions,
    fit,
    generate,
    params_dict,
)
from .common import reported, subcommand, tool, typed
from .config import compose


def stats(es: EventSet) -> dict[str, float]:
    td = es.td
    mask = es.valid_mask()
    out = {
        "events": len(es),
        "steps": int(mask.sum()),
        "length_min_s": float(es.length.min()) / 10,
        "length_max_s": float(es.length.max()) / 10,
    }
    log_h = torch.log(td["gap"][mask] / td["v"][mask].clamp_min(1e-6))
    out["headway_median"] = float(torch.quantile(torch.exp(log_h), 0.5))
    out["headway_lognormal_mu"] = float(log_h.mean())  # maximum-likelihood lognormal fit
    out["headway_lognormal_sigma"] = float(log_h.std(correction=0))
    for key, label in (("v_lead", "lead_speed"), ("v", "follower_speed"), ("gap", "gap"), ("rel", "rel_speed")):
        x = td[key][mask]
        out[f"{label}_median"] = float(torch.quantile(x, 0.5))
        out[f"{label}_mean"] = float(x.mean())
        out[f"{label}_max"] = float(x.max())
    return out


def _real_splits():
    try:
        return build_splits(typed(compose("evaluate", ["data=ngsim", "data.split=paper"])).data)
    except DataError as e:
        raise DataError(
            f"data.dir: this command compares with the real NGSIM training events, which are missing: {e}"
        ) from None


def _table(rows: dict[str, dict], ref: dict[str, dict], label: str) -> str:
    lines = [
        f"{'quantity':11s} | {label + ' vs real train':>28s} | {'real test vs real train':>24s}",
        f"{'':11s} | {'KS':>12s} {'W1':>15s} | {'KS':>10s} {'W1':>13s}",
    ]
    for q in QUANTITIES:
        lines.append(
            f"{q:11s} | {rows[q]['ks']:12.4f} {rows[q]['w1']:15.4f} | {ref[q]['ks']:10.4f} {ref[q]['w1']:13.4f}"
        )
    lines.append(
        f"{'sum KS':11s} | {sum(r['ks'] for r in rows.values()):12.4f} {'':15s} |"
        f" {sum(r['ks'] for r in ref.values()):10.4f}"
    )
    return "\n".join(lines)


def compare(overrides: list[str]) -> dict:
    cfg = typed(compose("evaluate", overrides))
    sp = build_splits(cfg.data)
    real = _real_splits()
    train = distributions(real.train.arrays())
    mine = distributions(sp.train.arrays() + sp.val.arrays() + sp.test.arrays())
    ref = distances(distributions(real.test.arrays()), train)
    d = distances(mine, train)
    print(
        f"[eco_torchrl] {sp.data} ({len(sp.train) + len(sp.val) + len(sp.test)} events) against the real training events"
        f" ({real.data}, {len(real.train)} events); units of W1: m/s, m, s, m/s^2, m/s^3"
    )
    print(_table(d, ref, "data"))
    return {"data": d, "real_test": ref}


def fit_synthetic(rest: list[str]) -> dict:
    p = argparse.ArgumentParser(prog="python -m eco_torchrl.data fit-synthetic")
    p.add_argument("--generations", type=int, default=25)
    p.add_argument("--population", type=int, default=12)
    p.add_argument("--runs", type=int, default=120, help="runs simulated per candidate")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None)
    p.add_argument("--from-defaults", action="store_true", help="start from SynthParams' defaults, not HAND_START")
    a = p.parse_args(rest)
    for k in ("generations", "population", "runs"):
        if getattr(a, k) < (4 if k == "population" else 1):
            raise DataError(f"--{k}: must be >= {4 if k == 'population' else 1}, got {getattr(a, k)}")
    torch.set_num_threads(1)
    real = _real_splits()
    print(f"[fit-synthetic] fitting the generator to the real training events ({real.data}, {len(real.train)} events)")
    t0 = time.perf_counter()
    start = SynthParams() if a.from_defaults else HAND_START
    fitted, history = fit(real.train.arrays(), a.generations, a.population, a.runs, a.seed, start=start)
    fit_s = time.perf_counter() - t0
    train = distributions(real.train.arrays())
    before = distances(distributions(generate(600, 0, params=start).arrays()), train)
    after = distances(distributions(generate(600, 0, params=fitted).arrays()), train)
    ref = distances(distributions(real.test.arrays()), train)
    print("[fit-synthetic] before (600 events, seed 0, the starting parameters):")
    print(_table(before, ref, "synthetic"))
    print("[fit-synthetic] after:")
    print(_table(after, ref, "synthetic"))
    print(f"[fit-synthetic] fitted in {fit_s:.0f} s; paste as SynthParams' defaults:")
    for k, v in params_dict(fitted).items():
        print(f"    {k}: float = {v}")
    out = Path(a.out) if a.out else Path("outputs/fit_synthetic") / time.strftime("%Y-%m-%d_%H-%M-%S")
    out.mkdir(parents=True, exist_ok=True)
    cmd = "python -m eco_torchrl.data fit-synthetic " + " ".join(rest)
    res = {
        "command": cmd.strip(),
        "real": real.data,
        "start": params_dict(start),
        "fitted": params_dict(fitted),
        "before": before,
        "after": after,
        "real_test": ref,
        "fit_seconds": fit_s,
        "history": history,
    }
    (out / "metrics.json").write_text(json.dumps(res, indent=2))
    print(f"[fit-synthetic] wrote {out / 'metrics.json'}")
    return res


@tool
def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    got = subcommand(argv, __doc__, ("stats", "extract", "convert", "compare", "fit-synthetic"))
    if isinstance(got, int):
        return got
    cmd, rest = got
    try:
        with reported():
            if cmd == "stats":
                cfg = typed(compose("evaluate", rest))
                all_events = cfg.split == "all"
                sp = load_all(cfg.data) if all_events else build_splits(cfg.data)
                print(f"[eco_torchrl] {sp.describe()}")
                print(
                    f"{'split':6s} {'events':>6s} {'steps':>7s} {'len s':>11s} {'lead med':>9s} {'foll med':>9s} {'gap med':>8s} {'gap max':>8s}"
                    f" {'hw med':>7s} {'hw ln-mu':>8s} {'hw ln-sd':>8s}"
                )
                for name in ("all",) if all_events else ("train", "val", "test"):
                    s = stats(sp.get(name))
                    print(
                        f"{name:6s} {s['events']:6d} {s['steps']:7d} {s['length_min_s']:5.1f}-{s['length_max_s']:<5.1f}"
                        f" {s['lead_speed_median']:9.2f} {s['follower_speed_median']:9.2f} {s['gap_median']:8.2f} {s['gap_max']:8.2f}"
                        f" {s['headway_median']:7.3f} {s['headway_lognormal_mu']:8.4f} {s['headway_lognormal_sigma']:8.4f}"
                    )
            elif cmd == "convert":
                p = argparse.ArgumentParser(prog="python -m eco_torchrl.data convert")
                p.add_argument("src")
                p.add_argument("out")
                a = p.parse_args(rest)
                es = load_files([a.src])
                save_events(a.out, es.arrays(), es.names)
                print(f"[eco_torchrl] {len(es)} events ({es.n_steps} steps) from {a.src} -> {a.out}")
            elif cmd == "compare":
                compare(rest)
            elif cmd == "fit-synthetic":
                fit_synthetic(rest)
            else:
                p = argparse.ArgumentParser(prog="python -m eco_torchrl.data extract")
                p.add_argument("csv")
                p.add_argument("out", nargs="?", help="output .npz (default: <csv stem>.npz)")
                p.add_argument("--min-duration", type=float, default=15.0)
                p.add_argument("--v-min", type=float, default=5.0)
                p.add_argument("--rel-max", type=float, default=2.5)
                a = p.parse_args(rest)
                out = Path(a.out) if a.out else Path(Path(a.csv).stem + ".npz")
                if out.suffix != ".npz":
                    raise DataError(
                        f"{out}: the extractor writes the pickle-free .npz event format; name the output *.npz"
                    )
                es = extract_csv(a.csv, min_duration=a.min_duration, v_min=a.v_min, rel_max=a.rel_max)
                save_events(out, es.arrays(), es.names)
                a.out = out
                print(f"[eco_torchrl] {len(es)} events ({es.n_steps} steps) from {a.csv} -> {a.out}")
    except ImportError as e:
        print(f"error: {cmd}: {e} (pip install '.[calibrate]')", file=sys.stderr)
        return 2
    return 0
