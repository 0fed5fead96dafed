"""The fuel-optimal follower problem (the oracle), shared by the IPOPT and the torch solver.

For one event of L recorded states (t = 0..L-1) with the lead's whole trajectory known, choose
a_0..a_{L-2} minimising  sum_t VT-Micro(v_t, clip(a_t, fuel_a_min, fuel_a_max)) dt  subject to

- the env's update (``physics.step_kinematics``, with the event's lead jumps added to the gap)
  and its speed floor: v_{t+1} = v_t + a_t dt >= v_min (so the env's max(., v_min) never acts);
- the action bounds env.a_min <= a_t <= env.a_max;
- a jerk bound |a_t - a_{t-1}| <= jerk_max dt for t = 1..L-2 (the steps the jerk metric reads);
- no collision (gap_t >= 0) and the gap rule gap_t >= g_req(v_t, v_lead_t) for t = 1..L-1:
  ``gap_rule=safety``: the safety layer's ``physics.safety.required_gap`` (cfg.safety's params);
  ``gap_rule=headway``: s0 + h_min v;
- the end position: the follower's distance (the metrics' trapezoid of speeds) at least the
  human's minus ``end_margin_m``, so that falling behind cannot save fuel; or, at equal distance
  with another controller, at least that controller's own distance in each event (``end_target``,
  ``Rules.end_dist``); either moved by ``end_offset_pct`` % of it, a move forward capped where the
  gap rule could no longer hold at the end (``end_distance``, ``end_reach``).

Feasibility: a recorded state can already break the gap rule (human gaps go down to 0.07 m,
cut-ins), and a human who ends closer than the rule allows makes the end position and the rule
incompatible.  The gap rule therefore carries a slack s_t >= 0 with an exact L1 penalty
(``slack_penalty`` mL per m and step, far above the fuel value of a metre of gap): the slack is
zero wherever the rule can be met, and the relaxation is reported per event.  Collision,
bounds, jerk and end position stay hard.

Smooth model for the solvers only: clip(a, fuel_a_min, .) becomes a softplus of width
``fuel_blend`` and VT-Micro's switch of polynomials at a = 0 (a small jump) a tanh blend of the
two exponents of the same width.  (The usual relaxation u >= a, u >= fuel_a_min is not valid
here: VT-Micro *decreases* in a below about -1.1 to -1.4 m/s^2 (by speed), see
``non_monotone_region``; a solver would then pick u > a and under-count fuel.)  The reported
fuel is always the exact env/metrics value, from replaying the oracle's accelerations through
the env.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Annotated, Optional

import numpy as np
import torch
from annotated_types import Ge, Gt, Lt

from ...params import (
    Check,
    ConfigError,
    Count,
    EcoError,
    EnvConfig,
    IDMParams,
    NonNegative,
    Positive,
    SafetyParams,
    Text,
    choice,
)
from ...physics.fuel import MS_TO_KMH, VT_MICRO_NEG, VT_MICRO_POS, vt_micro_fuel_rate
from ...physics.kinematics import step_kinematics
from ...physics.metrics import event_distance, step_masks
from ...physics.safety import required_gap


@dataclass
class OracleParams:
    """The ``oracle`` config node (conf/oracle.yaml)."""

    gap_rule: choice("safety", "headway") = "safety"  # safety (physics.safety.required_gap) | headway (s0 + h_min v)
    s0: NonNegative = 2.0  # m, headway rule only: IDM jam distance (Treiber et al. 2000), as safety.standstill_gap
    h_min: NonNegative = 1.0  # s, headway rule only
    jerk_max: Positive = 2.5  # m/s^3: ISO 15622 (ACC) comfort limit on the rate of change of acceleration
    end_margin_m: NonNegative = 0.0  # m the follower may end behind the human (or behind end_target's row)
    # the ceiling at equal distance: each event's end position is that of another run's row instead of the human's,
    # read from its trajectories.npz (evaluate.py save_trajectories=true), the file or the run dir holding it
    end_target: Optional[Text] = None
    end_row: Text = "ecofollower"  # end_target's row (a model of that evaluation)
    # the end position's offset from the human's (or end_target's) distance, % of it: the oracle's fuel-distance curve;
    # a move forward is capped, event by event, where the gap rule's gap to the leader's last position would not be left
    end_offset_pct: Annotated[float, Gt(-50), Lt(50)] = 0.0
    slack_penalty: Positive = 100.0  # mL per m and step of gap-rule relaxation
    fuel_blend: Positive = 0.05  # m/s^2, tanh width between VT-Micro's a>=0 and a<0 polynomials (solvers only)
    solver: choice("ipopt", "torch") = "ipopt"  # CasADi/IPOPT per event, or torch for all events at once
    # the energy minimised: vt_micro, or power:<vehicle> (a real vehicle's power model, its kinetic energy
    # counted at what braking recovers: physics/vehicle_energy.py; torch solver only)
    objective: Annotated[
        str, Check(lambda v: v == "vt_micro" or v.startswith("power:"), "must be vt_micro or power:<vehicle>")
    ] = "vt_micro"
    n_jobs: Count = 2  # IPOPT: joblib processes
    max_iter: Count = 3000  # IPOPT iterations per event
    tol: Positive = 1e-8  # IPOPT tolerance
    # solve the first k events with the other solver too and report the difference
    compare_events: Annotated[int, Ge(0)] = 20
    torch_outer: Count = 6  # torch solver: augmented-Lagrangian rounds
    torch_inner: Count = 200  # L-BFGS iterations per round
    torch_rho: Positive = 100.0  # initial penalty weight
    torch_coarse: Count = 10  # first stage: plan linear between knots this many steps apart (1: no coarse stage)
    check_tol: Positive = 1e-3  # constraint tolerance of the replay check (the env runs in float32)

    def rules(self, at: str) -> None:
        if self.objective != "vt_micro" and (self.solver != "torch" or self.compare_events):
            raise ConfigError(
                f"{at}objective",
                f"{self.objective!r} is solved by the torch solver only "
                "(oracle.solver=torch oracle.compare_events=0: IPOPT minimises VT-Micro)",
            )


@dataclass
class Behind:
    """The string's oracle: ``k`` human drivers behind the controlled car (``physics.platoon``'s rules:
    IDM ``driver``, braking at most ``b_max``, all starting at the controlled car's initial speed and
    the equilibrium gap), whose fuel joins the objective. Every one of their gaps is held at least
    ``gap_eps`` (IDM's own floor of the gap, ``physics.idm``): the plan may make no car behind collide.
    Each driver ends no further back than it does behind the recorded human (the end-position rule,
    for every car: a string that falls behind travels less and burns less)."""

    k: int
    driver: IDMParams
    b_max: float
    gap_eps: float = 0.1


@dataclass
class Rules:
    """Everything a solution is held to: the env's settings, the gap rule, the oracle's bounds, and
    (``behind``) the human drivers behind the controlled car whose fuel the string's oracle minimises too."""

    dt: float
    a_min: float
    a_max: float
    v_min: float
    gap_update: str
    fuel_a_min: float
    fuel_a_max: float
    a_emergency: float
    safety: SafetyParams
    p: OracleParams
    behind: Behind | None = None
    # event name -> the distance (m) its end position must reach (``end_target``'s row); None: the human's
    end_dist: dict[str, float] | None = None

    @classmethod
    def from_cfg(
        cls,
        env_cfg,
        safety: SafetyParams | None,
        p: OracleParams,
        behind: Behind | None = None,
        end_dist: dict[str, float] | None = None,
    ) -> "Rules":
        """The rules of ``env_cfg`` (EnvConfig or a mapping of its fields); the gap rule's safety
        parameters are ``safety``'s even where the layer is off (default: SafetyParams()); ``behind``:
        the string's oracle (None: the car alone); ``end_dist``: each event's end distance to reach
        (None: the human's)."""
        if safety is not None and not isinstance(safety, SafetyParams):  # a mapping of its fields
            safety = SafetyParams(**{k: safety[k] for k in SafetyParams.__dataclass_fields__ if k in safety})
        sp = safety if safety is not None else SafetyParams()
        e = EnvConfig.merged(env_cfg)
        return cls(
            e.dt,
            e.a_min,
            e.a_max,
            e.v_min,
            e.gap_update,
            e.fuel_a_min,
            e.fuel_a_max,
            e.a_emergency,
            sp,
            p,
            behind,
            end_dist,
        )

    def alone(self) -> "Rules":
        """The same rules for the car alone (no drivers behind)."""
        return dataclasses.replace(self, behind=None)

    def required_gap(self, v, v_lead):
        """The gap rule's smallest gap (m); only + - * /, so it runs on tensors and CasADi symbols."""
        if self.p.gap_rule == "headway":
            return self.p.s0 + self.p.h_min * v
        return required_gap(v, v_lead, self.safety, self.a_emergency, self.dt, self.gap_update)

    def gap_step(self, v, rel, a, v_lead_next):
        """Gap increment of one env step (without lead jumps): ``step_kinematics`` from gap 0, no floor."""
        _, dgap, _ = step_kinematics(v, 0.0 * v, rel, a, v_lead_next, self.dt, None, self.gap_update)
        return dgap


def _poly(K, V, A):
    """sum_ij K_ij V^i A^j by Horner (plain + and *: tensors or CasADi symbols)."""
    out = 0.0
    for i in (3, 2, 1, 0):
        row = ((K[i][3] * A + K[i][2]) * A + K[i][1]) * A + K[i][0]
        out = out * V + row
    return out


class TorchOps:
    exp, tanh = staticmethod(torch.exp), staticmethod(torch.tanh)

    @staticmethod
    def softplus(x):
        return torch.nn.functional.softplus(x)


class CasadiOps:
    @staticmethod
    def exp(x):
        import casadi as ca  # optional: the oracle extra (casadi)

        return ca.exp(x)

    @staticmethod
    def tanh(x):
        import casadi as ca  # optional: the oracle extra (casadi)

        return ca.tanh(x)

    @staticmethod
    def softplus(x):  # log(1 + e^x) without overflow
        import casadi as ca  # optional: the oracle extra (casadi)

        return ca.fmax(x, 0) + ca.log1p(ca.exp(-ca.fabs(x)))


def smooth_fuel_rate(v, a, a_lo: float, width: float, ops=TorchOps):
    """VT-Micro (mL/s) at clip(a, a_lo, .) made smooth for the solvers: the clip becomes
    a_lo + width softplus((a - a_lo)/width) and the a>=0 / a<0 polynomials are blended by
    tanh(u/width).  ``ops``: TorchOps or CasadiOps.  The caller keeps a <= fuel_a_max."""
    u = a_lo + width * ops.softplus((a - a_lo) / width)
    V, A = v * MS_TO_KMH, u * MS_TO_KMH
    s = 0.5 * (1.0 + ops.tanh(u / width))
    return 1000.0 * ops.exp(s * _poly(VT_MICRO_POS, V, A) + (1.0 - s) * _poly(VT_MICRO_NEG, V, A))


def non_monotone_region(a_lo: float, a_hi: float, v_lo: float = 4.0, v_hi: float = 40.0) -> dict:
    """Where the exact VT-Micro *decreases* in a on the clip range (grid 0.5 m/s x 0.005 m/s^2,
    the switch at a = 0 left out): the largest such a < 0 and the smallest a > 0 over the speeds.
    (At I-80 speeds the model falls with a below about -1.25 m/s^2, so the usual u >= a
    relaxation of the clip would be wrong: the solvers use a smooth clip instead.)"""
    v = torch.arange(v_lo, v_hi + 1e-9, 0.5, dtype=torch.float64)[:, None]
    a = torch.arange(a_lo, a_hi + 1e-9, 0.005, dtype=torch.float64)[None, :].expand(v.shape[0], -1)
    f = vt_micro_fuel_rate(v, a, a_lo, max(a_hi, 0.0))
    dec = (f[:, 1:] < f[:, :-1]) & ((a[:, :-1] > 0.01) | (a[:, 1:] < -0.01))
    am = a[:, :-1][dec]
    neg, pos = am[am < 0], am[am > 0]
    return {
        "decreasing_up_to_a": float(neg.max() + 0.005) if neg.numel() else None,
        "decreasing_from_a": float(pos.min()) if pos.numel() else None,
    }


@dataclass
class EventProblem:
    """One event's data, numpy float64 (what a joblib worker receives). No a_prev: the jerk bound leaves the
    first step free, as the jerk metric does; its replay reads ``EventSet.initial_accel``."""

    index: int
    name: str
    v0: float
    gap0: float
    v_lead: np.ndarray  # [L]
    jump: np.ndarray  # [L], lead jump added to the gap at step t
    end_dist: float  # m the follower's distance must reach (``end_distance``)
    human_accel: np.ndarray  # [L-1], a feasible-ish starting point
    human_v: np.ndarray | None = None  # [L], the recorded speeds (the string's oracle: the baseline string)

    @property
    def L(self) -> int:
        return len(self.v_lead)


def event_problems(es, rules: Rules) -> list[EventProblem]:
    td, dt = es.td, rules.dt
    acc, dist = es.human_accel(dt), end_distance(es, rules).tolist()
    out = []
    for i, L in enumerate(es.length.tolist()):
        v = td["v"][i, :L].double().numpy()
        out.append(
            EventProblem(
                i,
                es.names[i],
                float(v[0]),
                float(td["gap"][i, 0]),
                td["v_lead"][i, :L].double().numpy().copy(),
                td["lead_jump"][i, :L].double().numpy().copy(),
                dist[i],
                acc[i, : L - 1].double().numpy().copy(),
                v.copy(),
            )
        )
    return out


def human_distance(es, dt: float) -> torch.Tensor:
    """[N] m: the distance the end-position rule holds the follower to: the metrics' trapezoid of the
    recorded speeds."""
    return event_distance(es.td["v"].double(), es.length, dt)


def end_distance(es, rules: Rules, capped: bool = True) -> torch.Tensor:
    """[N] m: the distance each event's plan must reach: the human's (or ``rules.end_dist``'s, by event
    name), moved by ``end_offset_pct`` % of it, minus ``end_margin_m``. A move forward is ``capped``, event by
    event, at ``end_reach``: beyond it the plan could end only inside the gap rule or in the leader."""
    p = rules.p
    if rules.end_dist is None:
        base = human_distance(es, rules.dt)
    else:
        missing = [n for n in es.names if n not in rules.end_dist]
        if missing:
            raise EcoError(
                f"oracle.end_target: {len(missing)} of the {len(es)} events have no end position there "
                f"(first: {', '.join(missing[:3])}): it must be an evaluation of the same events"
            )
        base = torch.tensor([rules.end_dist[n] for n in es.names], dtype=torch.float64)
    shift = base * (p.end_offset_pct / 100.0)
    if capped and p.end_offset_pct > 0:
        shift = torch.minimum(shift, (end_reach(es, rules) - base).clamp_min(0.0))
    return base + shift - p.end_margin_m


def end_reach(es, rules: Rules) -> torch.Tensor:
    """[N] m: the furthest end position that leaves the gap rule's gap to the leader's last position (at the
    recorded last speeds): the human's distance plus the human's last gap beyond the rule's."""
    i, last = torch.arange(len(es)), es.length - 1
    td = es.td
    gap, v, vl = (td[k][i, last].double() for k in ("gap", "v", "v_lead"))
    return human_distance(es, rules.dt) + gap - rules.required_gap(v, vl)


@torch.no_grad()
def check_trajectories(traj: dict, plan_accel: torch.Tensor, es, rules: Rules) -> dict[str, torch.Tensor]:
    """Per-event constraint check of a trajectory the env produced (``env.recorded``) from the plan
    ``plan_accel`` [N, T]: each entry [N] is the largest violation (0 = met), in the constraint's
    unit.  ``gap_rule_m`` is the relaxation the rule needed (allowed, reported); the others are hard."""
    v, gap, acc = (traj[k].double() for k in ("v", "gap", "accel"))
    length = traj["length"]
    T = v.shape[1]
    state_m, step_m, jerk_m = step_masks(length, T)
    later = state_m.clone()
    later[:, 0] = False  # the initial state is the record's
    vl = es.td["v_lead"][:, :T].double()
    plan = plan_accel[:, :T].double()
    z = torch.zeros_like(v)

    def worst(x, m):
        return torch.where(m, x, z).clamp_min(0).amax(1)

    jerk = torch.zeros_like(acc)
    jerk[:, 1:] = (acc[:, 1:] - acc[:, :-1]).abs() / rules.dt
    dist = (0.5 * rules.dt * (v[:, :-1] + v[:, 1:]) * step_m[:, :-1]).sum(1)
    return {
        "accel_bounds": worst(torch.maximum(rules.a_min - plan, plan - rules.a_max), step_m),
        "replay_deviation": worst((plan - acc).abs(), step_m),  # the env clamped or floored the plan
        "speed_floor": worst(rules.v_min - v, later),
        "jerk": worst(jerk - rules.p.jerk_max, jerk_m),
        "collision": worst(-gap, later),
        "gap_rule_m": worst(rules.required_gap(v, vl) - gap, later),
        "end_position_m": (end_distance(es, rules)[: len(dist)] - dist).clamp_min(0),
    }


def exact_fuel_ml(v: np.ndarray, a: np.ndarray, rules: Rules) -> float:
    """Exact VT-Micro fuel (mL) of a plan, as the metrics count it."""
    f = vt_micro_fuel_rate(torch.as_tensor(v[:-1]), torch.as_tensor(a), rules.fuel_a_min, rules.fuel_a_max)
    return float(f.sum()) * rules.dt
