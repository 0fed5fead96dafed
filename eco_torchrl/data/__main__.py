"""python -m eco_torchrl.data stats [hydra overrides, e.g. data=ngsim] [split=all]
python -m eco_torchrl.data extract <ngsim.csv> [<out.npz>] [--min-duration 15] [--v-min 5] [--rel-max 2.5]
python -m eco_torchrl.data convert <events.npy|.mat> <out.npz>

``stats`` prints the dataset statistics the paper quotes (medians over all
time steps of lead speed, follower speed and gap) for every split, and the
maximum-likelihood lognormal fit of the human time headways (the reward's
headway_mu / headway_sigma); with ``split=all``, one row for every event.

``extract`` and ``convert`` write the pickle-free ``.npz`` event format
(``eco_torchrl.data.loaders``; ``extract`` defaults to ``<csv stem>.npz`` in the
current directory), which ``data=files`` reads without pickle.
"""

from __future__ import annotations

import argparse
import sys

import torch

from .events import DataError, EventSet
from .loaders import save_events


def stats(es: EventSet) -> dict[str, float]:
    td = es.td
    mask = torch.arange(td["v"].shape[1])[None, :] < es.length[:, None]
    out = {"events": len(es), "steps": int(mask.sum()),
           "length_min_s": float(es.length.min()) / 10, "length_max_s": float(es.length.max()) / 10}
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


def main(argv=None) -> int:
    from ..config import ConfigError

    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ("stats", "extract", "convert"):
        print(__doc__)
        return 2
    cmd, rest = argv[0], argv[1:]
    try:
        if cmd == "stats":
            from ..config import compose, validate
            from .splits import build_splits, load_all

            cfg = compose("evaluate", rest)
            validate(cfg)
            all_events = cfg.split == "all"
            sp = load_all(cfg.data) if all_events else build_splits(cfg.data)
            print(f"[eco_torchrl] {sp.describe()}")
            print(f"{'split':6s} {'events':>6s} {'steps':>7s} {'len s':>11s} {'lead med':>9s} {'foll med':>9s} {'gap med':>8s} {'gap max':>8s}"
                  f" {'hw med':>7s} {'hw ln-mu':>8s} {'hw ln-sd':>8s}")
            for name in ("all",) if all_events else ("train", "val", "test"):
                s = stats(sp.get(name))
                print(f"{name:6s} {s['events']:6d} {s['steps']:7d} {s['length_min_s']:5.1f}-{s['length_max_s']:<5.1f}"
                      f" {s['lead_speed_median']:9.2f} {s['follower_speed_median']:9.2f} {s['gap_median']:8.2f} {s['gap_max']:8.2f}"
                      f" {s['headway_median']:7.3f} {s['headway_lognormal_mu']:8.4f} {s['headway_lognormal_sigma']:8.4f}")
        elif cmd == "convert":
            from .loaders import load_files

            p = argparse.ArgumentParser(prog="python -m eco_torchrl.data convert")
            p.add_argument("src")
            p.add_argument("out")
            a = p.parse_args(rest)
            es = load_files([a.src])
            save_events(a.out, es.arrays(), es.names)
            print(f"[eco_torchrl] {len(es)} events ({es.n_steps} steps) from {a.src} -> {a.out}")
        else:
            from pathlib import Path

            from .extract import extract_csv

            p = argparse.ArgumentParser(prog="python -m eco_torchrl.data extract")
            p.add_argument("csv")
            p.add_argument("out", nargs="?", help="output .npz (default: <csv stem>.npz)")
            p.add_argument("--min-duration", type=float, default=15.0)
            p.add_argument("--v-min", type=float, default=5.0)
            p.add_argument("--rel-max", type=float, default=2.5)
            a = p.parse_args(rest)
            out = Path(a.out) if a.out else Path(Path(a.csv).stem + ".npz")
            if out.suffix != ".npz":
                raise DataError(f"{out}: the extractor writes the pickle-free .npz event format; name the output *.npz")
            es = extract_csv(a.csv, min_duration=a.min_duration, v_min=a.v_min, rel_max=a.rel_max)
            save_events(out, es.arrays(), es.names)
            a.out = out
            print(f"[eco_torchrl] {len(es)} events ({es.n_steps} steps) from {a.csv} -> {a.out}")
    except (DataError, ConfigError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except Exception as e:  # Hydra's own errors on a bad override (unknown key, wrong type)
        from hydra.errors import HydraException
        from omegaconf.errors import OmegaConfBaseException

        if not isinstance(e, (HydraException, OmegaConfBaseException)):
            raise
        print(f"error: {str(e).strip().splitlines()[0]}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
