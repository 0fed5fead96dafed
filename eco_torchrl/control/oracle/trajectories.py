"""The oracle's trajectory file and its replay through the env (what ``evaluate.py oracle=`` reads).

``oracle_trajectories.pt`` holds tensors, strings and numbers only (``torch.load(weights_only=True)``):
the event names, the data and split it was solved for, the plan ``accel`` [N, T] (float64), the
per-event convergence, the env settings it was solved under, and the config (YAML text).
"""

from __future__ import annotations

from pathlib import Path

import torch

from ...env.policies import replay_policy
from ...env.rollout import env_trajectories
from ...params import ORACLE_FILE, EcoError, EnvConfig

FILE = ORACLE_FILE
ENV_KEYS = ("dt", "a_min", "a_max", "v_min", "gap_update", "fuel_a_min", "fuel_a_max")


class OracleFileError(EcoError, ValueError):
    """A bad or mismatched oracle file; the message says what (apps print it as ``error: oracle: ...``)."""


def env_settings(env_cfg) -> dict:
    e = EnvConfig.merged(env_cfg)
    return {k: (str(getattr(e, k)) if k == "gap_update" else float(getattr(e, k))) for k in ENV_KEYS}


def save(
    path: Path,
    *,
    names,
    data: str,
    split: str,
    accel: torch.Tensor,
    length: torch.Tensor,
    converged: torch.Tensor,
    env_cfg,
    config_yaml: str,
    string: dict | None = None,
) -> Path:
    """``string``: the string's oracle's drivers ({"pattern", "driver", "b_max"}; None: the car alone)."""
    path = Path(path)
    tmp = path.with_suffix(".tmp")
    torch.save(
        {
            "format": "eco_torchrl.oracle/1",
            "names": list(names),
            "data": data,
            "split": split,
            "accel": accel.double().cpu(),
            "length": length.cpu(),
            "converged": converged.cpu(),
            "env": env_settings(env_cfg),
            "config": config_yaml,
            "string": string,
        },
        tmp,
    )
    tmp.replace(path)  # atomic: never a half-written file
    return path


def load(path) -> dict:
    p = Path(path)
    if p.is_dir():
        p = p / FILE
    if not p.is_file():
        raise OracleFileError(
            f"{path}: no {FILE} there (a run dir written by python -m eco_torchrl.oracle is expected)"
        )
    try:
        d = torch.load(p, weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is the same user error
        raise OracleFileError(f"{p}: unreadable ({type(e).__name__}: {e})") from None
    if not isinstance(d, dict) or d.get("format") != "eco_torchrl.oracle/1":
        raise OracleFileError(f"{p}: not an oracle trajectory file")
    d.setdefault("string", None)  # (files of the car-alone oracle before strings)
    d.setdefault("origin", None)  # (not None: relabelled states or stress scenarios, retired in 0.4.0)
    return d


def check_matches(d: dict, es, env_cfg, where: str = "", string: dict | None = None) -> None:
    """The file must be for exactly these events (names and count) and the same env settings; a string's
    oracle only for the same string (``string``: this evaluation's {"pattern", "driver", "b_max"}; a
    car-alone oracle is that car's plan, in any string)."""
    mine_s = d.get("string")
    if mine_s is not None and mine_s != string:
        have = "no string (platoon.pattern=av)" if string is None else f"the string {string}"
        raise OracleFileError(
            f"{where}the string's oracle for {mine_s}, this evaluation has {have}: "
            "evaluate with the same platoon settings"
        )
    names = list(d["names"])
    if len(names) != len(es):
        raise OracleFileError(
            f"{where}solved for {len(names)} events ({d['data']}, {d['split']}), this evaluation has {len(es)}"
        )
    if names != list(es.names):
        i = next(i for i, (a, b) in enumerate(zip(names, es.names)) if a != b)
        raise OracleFileError(
            f"{where}event {i} is {names[i]} in the oracle file but {es.names[i]} here "
            f"(solved for {d['data']}, {d['split']})"
        )
    if not torch.equal(d["length"].cpu(), es.length.cpu()):
        raise OracleFileError(f"{where}event lengths differ from this evaluation's events")
    mine = env_settings(env_cfg)
    diff = {k: (d["env"].get(k), v) for k, v in mine.items() if d["env"].get(k) != v}
    if diff:
        k, (a, b) = next(iter(diff.items()))
        raise OracleFileError(f"{where}solved with env.{k}={a}, this evaluation has env.{k}={b}")


def replay(es, accel: torch.Tensor, env_cfg, reward_cfg=None) -> dict[str, torch.Tensor]:
    """Drive the plan through the batched env (its own update, bounds and speed floor; no safety
    filter: the oracle keeps the gap rule itself, and the check reports where it was relaxed)."""
    return env_trajectories(es, replay_policy(accel), env_cfg, reward_cfg)


def oracle_trajectories(path, es, env_cfg, reward_cfg=None, string: dict | None = None) -> dict[str, torch.Tensor]:
    """Load ``path`` (an oracle run dir or its file), check it is for ``es`` (and ``string``:
    ``check_matches``), replay it."""
    d = load(path)
    check_matches(d, es, env_cfg, f"{path}: ", string)
    return replay(es, d["accel"], env_cfg, reward_cfg)
