"""Co-simulation in SUMO: the recorded car-following events driven inside SUMO.

Scenario (built at run time in a temporary directory, nothing binary is committed): one straight
single-lane road per event, all events side by side in one network and one SUMO simulation
(libsumo when it imports, else TraCI with the ``sumo`` binary), step length ``env.dt``.

- **Leader**: inserted ``gap0`` ahead of the follower (SUMO's position is the front bumper:
  gap = x_lead - length_lead - x_follower) at its recorded speed, with ``insertionChecks="none"``.
  With ``setSpeedMode(id, 0)`` (every check off) it is given ``setSpeed(v_lead[t+1])`` before
  the step t -> t+1: SUMO applies a commanded speed in the next step, so the realised speed at
  t+1 is the record (``lead_speed_err`` in the results checks it).
- **Follower**: SUMO's own IDM (``follower_vtype``: the project's IDM parameters, ``stepping``
  = dt so one IDM iteration per step, ``emergencyDecel = -env.a_min`` so SUMO clamps braking
  where the project clamps its action, desired speed ``desiredMaxSpeed = v0`` with speedFactor
  1), or a policy: each step the raw state (v, gap, rel) of all pairs is read from SUMO, the
  policy runs once on the [B, 3] batch and the follower gets ``setSpeed(max(v + a dt, floor))``
  with speedMode 0.
- **Position update**: ``step_method=euler`` (SUMO's default, x' = x + dt v') or ``ballistic``
  (x' = x + dt (v + v')/2). For both cars the gap then follows gap' = gap + dt rel' (the data
  files' convention, env ``gap_update=forward``) or gap' = gap + dt (rel + rel')/2 (the paper's
  trapezoid, env ``gap_update=trapezoid``).

The command is ``python -m eco_torchrl.sumo`` (``apps/sumo.py``).
"""

from __future__ import annotations

import math
import subprocess
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Optional

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ..data import EventSet
from ..env.safety import with_safety_filter
from ..physics import IDMParams
from ..physics.metrics import valid_mask
from ..physics.observation import ObsSpec, lead_preview, observation
from ..physics.platoon import equilibrium_gap
from . import SumoError, sumo_tool

# the project's gap update that each SUMO position update reproduces (see the module docstring)
MATCHING_GAP_UPDATE = {"euler": "forward", "ballistic": "trapezoid"}
VEH_LENGTH = 5.0  # m, SUMO's passenger default; the gap is bumper to bumper, so any length works
ROAD_SPEED = 60.0  # m/s, lane speed limit and vehicle maxSpeed: never binding (desired speed is IDM's v0)
START_POS = 20.0  # m, follower's initial front-bumper position
LANE_SPACING = 10.0  # m between the parallel roads (SUMO draws them; no interaction between edges)


def sumo_backend(use_libsumo: bool = True):
    """The libsumo module (in-process, fast) or traci (a SUMO process over a socket)."""
    if use_libsumo:
        try:
            import libsumo  # optional: the sumo extra

            return libsumo
        except ImportError:
            pass
    try:
        import traci  # optional: the sumo extra

        return traci
    except ImportError:
        raise SumoError("neither libsumo nor traci is installed (pip install '.[sumo]')") from None


def sumo_version() -> str:
    try:
        return str(sumo_backend().getVersion()[1])
    except Exception:  # noqa: BLE001 - only for the report
        return "unknown"


# --------------------------------------------------------------------------- scenario files
def follower_vtype(p: IDMParams, env_cfg, emergency_decel: Optional[float] = None) -> dict[str, str]:
    """SUMO vType attributes of an IDM follower with the project's IDM parameters
    (``emergency_decel``: SUMO's braking bound, default -env.a_min, the project's action clamp)."""
    e_decel = -float(env_cfg.a_min) if emergency_decel is None else float(emergency_decel)
    return {
        "carFollowModel": "IDM",
        "accel": repr(float(p.a)),
        "decel": repr(float(p.b)),
        "tau": repr(float(p.T)),
        "minGap": repr(float(p.s0)),
        "delta": repr(float(p.delta)),
        "stepping": repr(float(env_cfg.dt)),  # IDM iterations per step = max(1, int(dt/stepping + .5)) = 1
        "emergencyDecel": repr(e_decel),  # SUMO never brakes harder: by default the project's action clamp
        "desiredMaxSpeed": repr(float(p.v0)),  # IDM's v0 (SUMO >= 1.15); speedFactor 1 keeps it exact
        "maxSpeed": repr(ROAD_SPEED),
        "speedFactor": "1",
        "speedDev": "0",
        "sigma": "0",
        "length": repr(VEH_LENGTH),
    }


LEAD_VTYPE = {  # driven by setSpeed with speedMode 0: its own model and limits never act
    "accel": "20",
    "decel": "20",
    "emergencyDecel": "20",
    "minGap": "0",
    "maxSpeed": repr(ROAD_SPEED),
    "speedFactor": "1",
    "speedDev": "0",
    "sigma": "0",
    "length": repr(VEH_LENGTH),
}


def _attrs(d: dict[str, str]) -> str:
    return " ".join(f'{k}="{v}"' for k, v in d.items())


def write_scenario(
    workdir: Path, es: EventSet, follower_type: dict[str, str], road_length: float, behind: tuple | None = None
) -> tuple[Path, Path]:
    """Network (one straight road per event, via netconvert from plain XML) and routes (one
    leader-follower pair per event, all departing at t=0 at their recorded initial state). ``behind``:
    (k, the drivers' vType, their initial gaps [N]) of k SUMO IDM drivers behind every follower
    (``b{i}_{j}``), at the follower's speed, each that gap behind the car ahead."""
    workdir = Path(workdir)
    N = len(es)
    nodes = (
        ["<nodes>"]
        + [
            f'  <node id="a{i}" x="0" y="{i * LANE_SPACING}"/><node id="b{i}" x="{road_length}" y="{i * LANE_SPACING}"/>'
            for i in range(N)
        ]
        + ["</nodes>"]
    )
    edges = (
        ["<edges>"]
        + [f'  <edge id="e{i}" from="a{i}" to="b{i}" numLanes="1" speed="{ROAD_SPEED}"/>' for i in range(N)]
        + ["</edges>"]
    )
    (workdir / "roads.nod.xml").write_text("\n".join(nodes) + "\n")
    (workdir / "roads.edg.xml").write_text("\n".join(edges) + "\n")
    net = workdir / "roads.net.xml"
    cmd = [
        str(sumo_tool("netconvert")),
        "--node-files",
        str(workdir / "roads.nod.xml"),
        "--edge-files",
        str(workdir / "roads.edg.xml"),
        "--no-internal-links",
        "true",
        "--no-turnarounds",
        "true",
        "-o",
        str(net),
        "--no-warnings",
        "true",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0 or not net.is_file():
        raise SumoError(f"netconvert failed: {r.stderr.strip()[-400:]}")
    td = es.td
    gap0, v0, vl0 = td["gap"][:, 0].tolist(), td["v"][:, 0].tolist(), td["v_lead"][:, 0].tolist()
    max_dist = float((td["v_lead"].max(dim=1).values * es.length * 0.1).max())
    if START_POS + max(gap0) + VEH_LENGTH + max_dist * 1.2 + (behind[0] * 100.0 if behind else 0.0) > road_length:
        raise SumoError(
            f"sumo.road_length={road_length} m is too short for these events (need > {max_dist * 1.2:.0f} m)"
        )
    k, gaps = (0, None) if behind is None else (int(behind[0]), behind[2].tolist())
    start = START_POS + (k * (VEH_LENGTH + max(gaps)) if k else 0.0)  # room for the drivers behind
    rou = [
        "<routes>",
        f'  <vType id="lead" {_attrs(LEAD_VTYPE)}/>',
        f'  <vType id="follower" {_attrs(follower_type)}/>',
    ]
    if k:
        rou.append(f'  <vType id="driver" {_attrs(behind[1])}/>')
    for i in range(N):
        rou.append(f'  <route id="r{i}" edges="e{i}"/>')
        rou.append(
            f'  <vehicle id="l{i}" type="lead" route="r{i}" depart="0" departLane="0" '
            f'departPos="{start + gap0[i] + VEH_LENGTH!r}" departSpeed="{vl0[i]!r}" insertionChecks="none"/>'
        )
        rou.append(
            f'  <vehicle id="f{i}" type="follower" route="r{i}" depart="0" departLane="0" '
            f'departPos="{start!r}" departSpeed="{v0[i]!r}" insertionChecks="none"/>'
        )
        for j in range(k):
            rou.append(
                f'  <vehicle id="b{i}_{j}" type="driver" route="r{i}" depart="0" departLane="0" '
                f'departPos="{start - (j + 1) * (VEH_LENGTH + gaps[i])!r}" departSpeed="{v0[i]!r}" '
                'insertionChecks="none"/>'
            )
    rou.append("</routes>")
    routes = workdir / "pairs.rou.xml"
    routes.write_text("\n".join(rou) + "\n")
    return net, routes


@contextmanager
def sumo_simulation(net: Path, routes: Path, dt: float, step_method: str, use_libsumo: bool = True):
    S = sumo_backend(use_libsumo)
    args = [
        str(sumo_tool("sumo")),
        "-n",
        str(net),
        "-r",
        str(routes),
        "--step-length",
        repr(float(dt)),
        "--step-method.ballistic",
        "true" if step_method == "ballistic" else "false",
        "--begin",
        "0",
        "--seed",
        "0",
        "--time-to-teleport",
        "-1",
        "--collision.action",
        "none",
        "--no-step-log",
        "true",
        "--no-warnings",
        "true",
        "--duration-log.disable",
        "true",
    ]
    S.start(args)
    try:
        yield S
    finally:
        S.close()


# --------------------------------------------------------------------------- the co-simulation
# (raw state [B, 3] (v, gap, rel), the last realised acceleration [B], the leader's speeds v_lead[t - j],
# j = 0..H [B, H + 1][, its preview v_lead[t + k] [B, K]]) -> acceleration [B], or (acceleration, {flag:
# bool [B]}) (the safety filter's flags); H = the controller's ``lead_history`` attribute (0 if it has none),
# the look-aheads k its ``preview_steps`` (the recorded leader's, which SUMO replays; none if it has none)
Controller = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
FLAGS = ("shield_active", "emergency_brake")


@torch.no_grad()
def cosimulate(
    es: EventSet,
    env_cfg,
    idm: IDMParams,
    step_method: str = "ballistic",
    controller: Optional[Controller] = None,
    v_floor: float = 0.0,
    road_length: float = 10000.0,
    use_libsumo: bool = True,
    progress_every: int = 0,
    log=print,
    emergency_decel: Optional[float] = None,
    behind: tuple | None = None,
) -> dict[str, torch.Tensor]:
    """Drive every event of ``es`` in one SUMO simulation; returns trajectories in the env's form
    (``v, gap, rel, accel`` [N, T] float64, accel[:, t] applied from t to t+1, ``length`` [N]) and
    ``lead_speed_err`` [N, T] (realised - recorded leader speed).

    ``controller=None``: SUMO's IDM drives the follower (accel = (v' - v)/dt as SUMO realised it).
    Else the follower gets setSpeed(max(v + a dt, ``v_floor``)) with a = controller(state); ``accel`` is
    the realised (v' - v)/dt, as the env records it, and ``accel_cmd`` the command.  As in the env, an event
    ends at its last recorded step or at a collision (gap < 0).  ``behind``: (k, the drivers' IDMParams,
    b_max) of k of SUMO's IDM drivers behind every follower (``physics/platoon.py``'s rules: the
    follower's speed, the equilibrium gap, braking at most b_max): ``behind_v`` and ``behind_gap``
    [N, k, T] in the result."""
    if es.has_lead_jumps:
        raise SumoError("events with lead jumps (cut-ins/cut-outs) are not supported in SUMO co-simulation")
    dt = float(env_cfg.dt)
    N, T = es.td["v"].shape
    length = es.length.clone()
    v_lead = es.td["v_lead"].double()
    v_lead_rows = v_lead.tolist()  # python floats: indexing a tensor per vehicle and step is slow
    out = {
        k: torch.zeros(N, T, dtype=torch.float64) for k in ("v", "gap", "rel", "accel", "accel_cmd", "lead_speed_err")
    }
    out_len = torch.ones(N, dtype=torch.long)
    a0 = es.initial_accel(dt).double()  # the acceleration before the first step, as in the env
    past = torch.arange(int(getattr(controller, "lead_history", 0)) + 1)
    ahead = list(getattr(controller, "preview_steps", []))
    k = 0 if behind is None else int(behind[0])
    if k:
        drv = behind[1]
        gaps = equilibrium_gap(es.td["v"][:, 0].double(), drv)
        out["behind_v"] = torch.zeros(N, k, T, dtype=torch.float64)
        out["behind_gap"] = torch.zeros(N, k, T, dtype=torch.float64)
        scenario_behind = (k, follower_vtype(drv, env_cfg, float(behind[2])), gaps)
    with tempfile.TemporaryDirectory(prefix="eco_sumo_") as tmp:
        net, routes = write_scenario(
            Path(tmp), es, follower_vtype(idm, env_cfg, emergency_decel), road_length, scenario_behind if k else None
        )
        with sumo_simulation(net, routes, dt, step_method, use_libsumo) as S:
            tc = S.constants  # libsumo re-exports traci.constants

            S.simulationStep()  # inserts every pair at its recorded initial state (t = 0)
            ids = [(f"l{i}", f"f{i}") for i in range(N)]
            for li, fi in ids:
                S.vehicle.setSpeedMode(li, 0)
                S.vehicle.setLaneChangeMode(li, 0)
                S.vehicle.setLaneChangeMode(fi, 0)
                if controller is not None:
                    S.vehicle.setSpeedMode(fi, 0)
                for vid in (li, fi):
                    S.vehicle.subscribe(vid, [tc.VAR_SPEED, tc.VAR_LANEPOSITION])
            for i in range(N):
                for j in range(k):
                    S.vehicle.setLaneChangeMode(f"b{i}_{j}", 0)
                    S.vehicle.subscribe(f"b{i}_{j}", [tc.VAR_SPEED, tc.VAR_LANEPOSITION])

            def read_behind(idx: list[int], t: int, xf: torch.Tensor) -> None:
                res = S.vehicle.getAllSubscriptionResults()
                st = torch.tensor(
                    [
                        [[res[f"b{i}_{j}"][tc.VAR_SPEED], res[f"b{i}_{j}"][tc.VAR_LANEPOSITION]] for j in range(k)]
                        for i in idx
                    ],
                    dtype=torch.float64,
                ).reshape(-1, k, 2)
                x = torch.cat([xf[:, None], st[..., 1]], dim=1)
                out["behind_v"][idx, :, t] = st[..., 0]
                out["behind_gap"][idx, :, t] = x[:, :-1] - VEH_LENGTH - x[:, 1:]

            def read(idx: list[int]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
                res = S.vehicle.getAllSubscriptionResults()
                st = torch.tensor(
                    [
                        [
                            res[ids[i][1]][tc.VAR_SPEED],
                            res[ids[i][1]][tc.VAR_LANEPOSITION],
                            res[ids[i][0]][tc.VAR_SPEED],
                            res[ids[i][0]][tc.VAR_LANEPOSITION],
                        ]
                        for i in idx
                    ],
                    dtype=torch.float64,
                ).reshape(-1, 4)
                v, xf, vl, xl = st.unbind(-1)
                if k:
                    read_behind(idx, step_now[0], xf)
                return v, xl - VEH_LENGTH - xf, vl

            active = list(range(N))
            step_now = [0]  # the step whose state ``read`` reads
            v, gap, vl = read(active)
            out["v"][:, 0], out["gap"][:, 0], out["rel"][:, 0] = v, gap, vl - v
            out["lead_speed_err"][:, 0] = vl - v_lead[:, 0]
            t0 = time.perf_counter()
            for t in range(T - 1):
                idx = torch.tensor(active, dtype=torch.long)
                if controller is not None:
                    state = torch.stack([v, gap, vl - v], -1)
                    a_prev = a0[idx] if t == 0 else out["accel"][idx, t - 1]
                    steps = (t - past).clamp_min(0)[None]
                    lead = out["v"][idx[:, None], steps] + out["rel"][idx[:, None], steps]  # as SUMO realised it
                    told = [lead_preview(v_lead, length, idx, torch.full_like(idx, t), ahead)] if ahead else []
                    a_cmd = controller(state, a_prev, lead, *told)
                    if isinstance(a_cmd, tuple):
                        a_cmd, flags = a_cmd
                        for key, f in flags.items():
                            out.setdefault(key, torch.zeros(N, T, dtype=torch.bool))[idx, t] = f.reshape(-1)
                    a_cmd = a_cmd.double().reshape(-1)
                    v_cmd = (v + a_cmd * dt).clamp_min(v_floor)
                    for i, vc in zip(active, v_cmd.tolist()):
                        S.vehicle.setSpeed(ids[i][1], vc)
                for i in active:
                    S.vehicle.setSpeed(ids[i][0], v_lead_rows[i][t + 1])
                S.simulationStep()
                step_now[0] = t + 1
                v_n, gap_n, vl_n = read(active)
                if controller is not None:
                    out["accel_cmd"][idx, t] = a_cmd
                    if "emergency_brake" in out:  # what the car did: realised below a_min
                        out["emergency_brake"][idx, t] = (v_n - v) / dt < float(env_cfg.a_min) - 1e-6
                out["accel"][idx, t] = (v_n - v) / dt
                out["v"][idx, t + 1], out["gap"][idx, t + 1], out["rel"][idx, t + 1] = v_n, gap_n, vl_n - v_n
                out["lead_speed_err"][idx, t + 1] = vl_n - v_lead[idx, t + 1]
                out_len[idx] = t + 2
                ended = (((t + 2) >= length[idx]) | (gap_n < 0)).tolist()
                keep = []
                for k_, i in enumerate(active):
                    if ended[k_]:
                        for vid in ids[i] + tuple(f"b{i}_{j}" for j in range(k)):
                            S.vehicle.unsubscribe(vid)
                            S.vehicle.remove(vid)
                    else:
                        keep.append(k_)
                if not keep:
                    break
                active = [active[k] for k in keep]
                v, gap, vl = v_n[keep], gap_n[keep], vl_n[keep]
                if progress_every and (t + 1) % progress_every == 0:
                    log(
                        f"[eco_torchrl.sumo] {step_method}: step {t + 1}/{T - 1}, {len(active)} pairs driving, "
                        f"{time.perf_counter() - t0:.1f} s"
                    )
    out["length"] = out_len
    return out


# --------------------------------------------------------------------------- comparisons
def trajectory_deviation(a: dict, b: dict) -> dict[str, float]:
    """|a - b| of the follower's gap and speed over every state both trajectories reached."""
    L = torch.minimum(a["length"], b["length"])
    T = min(a["v"].shape[1], b["v"].shape[1])
    mask = valid_mask(L, T)
    out = {}
    for key, name in (("gap", "gap"), ("v", "speed")):
        e = (a[key][:, :T].double() - b[key][:, :T].double()).abs()[mask]
        out[f"{name}_abs_median"] = float(e.median())
        out[f"{name}_abs_p99"] = float(torch.quantile(e, 0.99))
        out[f"{name}_abs_max"] = float(e.max())
    out["n_states"] = int(mask.sum())
    return out


def policy_controller(policy, safety, env_cfg) -> Controller:
    """A trained policy (raw observation -> action, ``rl.policy.load_policy``) as a controller of raw
    states, behind the safety filter when ``safety`` is given (the filter reads the raw state); it
    observes what it was trained on (its ``obs_spec``, ``physics/observation.py``)."""
    spec = getattr(policy, "obs_spec", ObsSpec())
    dt = float(env_cfg.dt)
    policy = with_safety_filter(policy, safety, env_cfg)

    def control(state: torch.Tensor, a_prev: torch.Tensor, lead: torch.Tensor, preview=None) -> torch.Tensor:
        s = state.to(torch.float32)
        pv = None if preview is None else preview.to(s.dtype)
        obs = observation(spec, s[:, 0], s[:, 1], s[:, 2], a_prev.to(s.dtype), lead.to(s.dtype), dt, pv)
        td = TensorDict({"observation": obs, "state": s}, batch_size=[s.shape[0]])
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            td = policy(td)
        a = td.get("action").reshape(-1)
        if safety is None:
            return a
        return a, {k: td.get(k).reshape(-1) for k in FLAGS}

    control.lead_history = spec.history
    control.preview_steps = spec.preview_steps(dt)
    return control


def _fmt(x: float) -> str:
    return (
        "-" if x is None or (isinstance(x, float) and math.isnan(x)) else (f"{x:.3g}" if abs(x) < 1e-2 else f"{x:.4f}")
    )


def deviation_table(rows: dict[str, dict]) -> str:
    cols = [
        ("gap_abs_median", "gap med"),
        ("gap_abs_p99", "gap p99"),
        ("gap_abs_max", "gap max"),
        ("speed_abs_median", "speed med"),
        ("speed_abs_p99", "speed p99"),
        ("speed_abs_max", "speed max"),
    ]
    lines = [
        "| comparison | " + " | ".join(f"{c} ({'m' if k.startswith('gap') else 'm/s'})" for k, c in cols) + " |",
        "|" + "---|" * (len(cols) + 1),
    ]
    for name, d in rows.items():
        lines.append(f"| {name} | " + " | ".join(_fmt(d[k]) for k, _ in cols) + " |")
    return "\n".join(lines) + "\n"


def lead_speed_error(tr: dict) -> float:
    """max |realised - recorded| leader speed over every state of a co-simulation (m/s)."""
    T = tr["v"].shape[1]
    mask = valid_mask(tr["length"], T)
    return float(tr["lead_speed_err"].abs()[mask].max())
