"""The EcoFollower reward, a pure tensor function: w_ttc*F_ttc + w_headway*F_headway + w_fuel*F_fuel + w_jerk*F_jerk
[+ w_far*F_far, the catch-up term] [+ w_brake*F_brake, the comfort term on braking below the comfort
bound, off unless w_brake > 0] [+ w_fuel_behind*F_fuel(the cars behind's mean fuel rate), the string term,
off unless w_fuel_behind > 0] - penalty*collision.

``RewardParams`` is also the typed schema of the ``reward`` config group; it lives here, beside the
fuel-model registry its ``fuel_model`` names, so the schema (config.py) needs no env (torchrl)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Annotated

import torch
from annotated_types import Gt

from ..params import MAY_BE_INF, Check, ConfigError, NonNegative, Positive
from .fuel_models import MIX_PREFIX, POWER_PREFIX, REWARD_FUEL_MODELS, FuelModelError, mix_parts, reward_scale_factor
from .indicators import f_brake, f_far, f_fuel, f_headway, f_jerk, f_ttc

_FUEL = (
    f"must be one of {', '.join(REWARD_FUEL_MODELS)}, {POWER_PREFIX}<vehicle> or {MIX_PREFIX}<w>*<model>+<w>*<model> "
    "of those (e.g. mix:0.5*vt_micro+0.5*phemlight5)"
)


def _reward_model(v: str) -> bool:
    """A model that can drive F_fuel: a torch model with its humans' mean (or a power model; its vehicle is
    checked where it is built), or a mix of such models."""
    if v in REWARD_FUEL_MODELS or v.startswith(POWER_PREFIX):
        return True
    if not v.startswith(MIX_PREFIX):
        return False
    try:
        return all(_reward_model(m) for _, m in mix_parts(v))  # (mix_parts refuses a mix inside a mix)
    except FuelModelError:
        return False


@dataclass
class RewardParams:
    """Every weight and constant of the reward; also the typed schema of the ``reward`` config group.

    Defaults are eco_torchrl's (``conf/reward/default.yaml``); the paper's printed reward is
    ``conf/reward/paper.yaml`` (mu 0.4226, sigma 0.5436, fuel_scale 1, headway_max inf).
    """

    w_ttc: NonNegative = 1.0  # weight of F_ttc, the safety term
    # weight of F_headway, the efficiency term (0.6 since 0.9.0: chosen on the validation events by
    # `report select`'s rule over three energy models, the string behind and the stress families, docs/distance.md; the paper: 1)
    w_headway: NonNegative = 0.6
    w_fuel: NonNegative = 1.0  # weight of F_fuel, the VT-Micro fuel term
    w_jerk: NonNegative = 1.0  # weight of F_jerk, the comfort term
    ttc_threshold: Positive = 4.0  # s: F_ttc = ln(TTC/4) for 0 <= TTC <= 4
    ttc_eps: Positive = 0.01  # s: TTC floor inside the log
    headway_mu: float = 0.4579  # fitted to the paper split's training humans; the paper uses 0.4226
    headway_sigma: Positive = 0.43659  # Zhu et al. (2020) code; the paper prints 0.5436
    headway_max: Annotated[float, Gt(0), MAY_BE_INF] = (
        4.0  # s: F_headway = -1 above it (falling-behind penalty; inf = paper)
    )
    fuel_scale: Positive = 5.0  # F_fuel = -fuel_rate[mL/s] / fuel_scale (1 = paper)
    jerk_scale: Positive = 3600.0  # F_jerk = -jerk^2 / jerk_scale
    collision_penalty: NonNegative = 100.0  # reward lost on a collision (gap < 0), which ends the episode
    # the catch-up term (indicators.f_far): w_far x -log(1 + [gap - far_gap0 - headway_max v]_+ / far_scale),
    # a reason to close a gap beyond the headway band (0: off, the flat -1 beyond headway_max only; the
    # default 2 was chosen on the validation events and validation stress scenarios: docs/catch_up.md)
    w_far: NonNegative = 2.0
    far_gap0: NonNegative = 10.0  # m: standstill allowance (a car queued behind a stopped leader pays nothing)
    far_scale: Positive = 50.0  # m
    # the comfort term (indicators.f_brake): w_brake x -([brake_bound - a]_+)^2 on the realised acceleration, i.e.
    # on the emergency braking the safety filter adds below the comfort bound (0: off)
    w_brake: NonNegative = 0.0
    brake_bound: float = -2.0  # m/s^2: the comfort bound, env.a_min's default
    # the fuel model of F_fuel (physics/fuel_models.py: vt_micro | phemlight5); its rate is divided
    # by fuel_scale x the model's human-mean ratio to VT-Micro, so F_fuel keeps VT-Micro's mean
    fuel_model: Annotated[str, Check(_reward_model, _FUEL)] = "vt_micro"
    # the string term: w_fuel_behind x F_fuel of the mean fuel rate of the human drivers behind the car
    # (platoon.pattern='av human*<n>' in training; on the own fuel term's scale; 0: off)
    w_fuel_behind: NonNegative = 0.0

    def rules(self, at: str) -> None:
        if self.w_far and not math.isfinite(self.headway_max):
            raise ConfigError(
                f"{at}w_far",
                f"> 0 needs a finite {at}headway_max (the catch-up term measures the gap beyond it): with "
                f"headway_max=.inf set {at}w_far=0",
            )

    @classmethod
    def from_cfg(cls, cfg) -> "RewardParams":
        """The parameters of a ``RewardParams`` or of a mapping of (some of) its fields (the rest: defaults)."""
        if isinstance(cfg, cls):
            return cfg
        d = cls()
        p = cls(
            **{k: (str if k == "fuel_model" else float)(cfg.get(k, getattr(d, k))) for k in cls.__dataclass_fields__}
        )
        p.fuel_scale_effective  # an unknown or unusable fuel model fails here  # noqa: B018
        return p

    @property
    def fuel_scale_effective(self) -> float:
        """F_fuel = -rate / fuel_scale_effective, rate in the fuel model's native unit (VT-Micro: mL/s,
        so exactly ``fuel_scale``; PHEMlight5: g/s, ``fuel_scale`` x its human-mean ratio)."""
        return self.fuel_scale * reward_scale_factor(self.fuel_model)


WEIGHTS = ("w_ttc", "w_headway", "w_fuel", "w_jerk", "w_far", "w_brake", "w_fuel_behind")  # the terms' weights


def slot_params(rewards: list, index: torch.Tensor, device="cpu") -> RewardParams:
    """One ``RewardParams`` for a batch whose slots take their weights from several: slot s from
    ``rewards[index[s]]`` (each a config or ``RewardParams``). A weight that differs between them becomes a
    tensor over the slots; the rest must agree (``ValueError`` naming the first that does not)."""
    ps = [RewardParams.from_cfg(r) for r in rewards]
    if len(ps) != int(index.max()) + 1:
        raise ValueError(f"reward: one reward config per slot group ({int(index.max()) + 1}), got {len(ps)}")
    first = ps[0]
    other = [
        k
        for k in RewardParams.__dataclass_fields__
        if k not in WEIGHTS and any(getattr(p, k) != getattr(first, k) for p in ps)
    ]
    if other:
        raise ValueError(f"reward: the slot groups may differ only in {', '.join(WEIGHTS)}; {other[0]} differs")
    out = dataclasses.replace(first)
    for k in WEIGHTS:
        vals = [getattr(p, k) for p in ps]
        if len(set(vals)) > 1:
            setattr(out, k, torch.tensor(vals, dtype=torch.float32, device=device)[index])
    return out


def _on(w) -> bool:
    """Whether an optional term is computed: its weight is not 0 (per-slot weights: for any slot; a slot
    whose weight is 0 adds 0 x the term, which leaves its reward bit for bit)."""
    return bool((w != 0).any()) if isinstance(w, torch.Tensor) else bool(w)


def reward_terms(
    ttc_s, headway_s, jerk_ms3, fuel_ml_s, p: RewardParams, gap=None, v=None, accel=None, fuel_behind=None
) -> dict[str, torch.Tensor]:
    """The reward's terms; ``F_far`` (the catch-up term) needs the new state's ``gap`` and ``v``,
    ``F_brake`` (the comfort term) the realised acceleration ``accel``, ``F_fuel_behind`` (the string
    term) the mean fuel rate of the drivers behind, ``fuel_behind``."""
    t = {
        "F_ttc": f_ttc(ttc_s, p.ttc_threshold, p.ttc_eps),
        "F_headway": f_headway(headway_s, p.headway_mu, p.headway_sigma, p.headway_max),
        "F_jerk": f_jerk(jerk_ms3, p.jerk_scale),
        "F_fuel": f_fuel(fuel_ml_s, p.fuel_scale_effective),
    }
    if _on(p.w_far):
        if gap is None or v is None:
            raise ValueError("reward.w_far > 0: the reward needs the state's gap and speed")
        t["F_far"] = f_far(gap, v, p.headway_max, p.far_gap0, p.far_scale)
    if _on(p.w_brake):
        if accel is None:
            raise ValueError("reward.w_brake > 0: the reward needs the realised acceleration")
        t["F_brake"] = f_brake(accel, p.brake_bound)
    if _on(p.w_fuel_behind) and fuel_behind is not None:  # (an env without drivers behind: no string term)
        t["F_fuel_behind"] = f_fuel(fuel_behind, p.fuel_scale_effective)
    return t


def reward(
    ttc_s, headway_s, jerk_ms3, fuel_ml_s, collision, p: RewardParams, gap=None, v=None, accel=None, fuel_behind=None
) -> torch.Tensor:
    """The step reward of the new state (``gap``, ``v``: needed only by the catch-up term, w_far > 0;
    ``accel``, the realised acceleration, only by the comfort term, w_brake > 0; ``fuel_behind``, the
    drivers behind's mean fuel rate, only by the string term, w_fuel_behind > 0)."""
    t = reward_terms(ttc_s, headway_s, jerk_ms3, fuel_ml_s, p, gap, v, accel, fuel_behind)
    r = p.w_ttc * t["F_ttc"] + p.w_headway * t["F_headway"] + p.w_fuel * t["F_fuel"] + p.w_jerk * t["F_jerk"]
    if _on(p.w_far):
        r = r + p.w_far * t["F_far"]
    if _on(p.w_brake):
        r = r + p.w_brake * t["F_brake"]
    if "F_fuel_behind" in t:
        r = r + p.w_fuel_behind * t["F_fuel_behind"]
    return r - p.collision_penalty * collision.to(r.dtype)
