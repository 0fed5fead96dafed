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

Command line (Hydra-style overrides on ``conf/sumo.yaml``, composed with ``config.compose``)::

    python -m eco_torchrl.sumo idm data=ngsim [sumo.step_method=both|euler|ballistic]
    python -m eco_torchrl.sumo policy data=ngsim checkpoint=<run dir or .pt> [safety=none]

Each run writes ``outputs/sumo/<time>/`` (or ``out=<dir>``): ``metrics.json``, ``table.md``
and ``timing.json`` (wall times, kept out of metrics.json so that it is deterministic).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import torch
from hydra.core.config_store import ConfigStore

from ..config import _Common
from ..data import EventSet
from ..physics import IDMParams
from ..physics.metrics import valid_mask

STEP_METHODS = ("euler", "ballistic")
# the project's gap update that each SUMO position update reproduces (see the module docstring)
MATCHING_GAP_UPDATE = {"euler": "forward", "ballistic": "trapezoid"}
VEH_LENGTH = 5.0  # m, SUMO's passenger default; the gap is bumper to bumper, so any length works
ROAD_SPEED = 60.0  # m/s, lane speed limit and vehicle maxSpeed: never binding (desired speed is IDM's v0)
START_POS = 20.0  # m, follower's initial front-bumper position
LANE_SPACING = 10.0  # m between the parallel roads (SUMO draws them; no interaction between edges)


@dataclass
class SumoOptions:
    step_method: str = "both"  # euler | ballistic | both (idm); policy: euler | ballistic
    road_length: float = 10000.0  # m, longer than any event's distance (events <= 50.3 s)
    use_libsumo: bool = True  # False: TraCI over a socket (slower; for debugging)
    progress_every: int = 100  # steps between progress lines (0: quiet)
    emergency_decel: Optional[float] = None  # m/s^2, IDM follower's SUMO emergencyDecel; None: -env.a_min (SUMO's passenger default: 9)


@dataclass
class SumoAppConfig(_Common):
    mode: str = "idm"  # idm | policy (also the first positional argument of the command)
    checkpoint: Optional[str] = None  # policy mode: a run dir (best.pt) or a .pt file
    split: str = "test"
    out: Optional[str] = None  # run dir; default outputs/sumo/<time>
    threads: int = 1
    sumo: SumoOptions = field(default_factory=SumoOptions)


ConfigStore.instance().store(name="sumo_schema", node=SumoAppConfig)


# SUMO's binaries and its error: one home, the package (eco_torchrl/sumo/__init__.py)
from . import SumoError, sumo_tool  # noqa: E402


def sumo_backend(use_libsumo: bool = True):
    """The libsumo module (in-process, fast) or traci (a SUMO process over a socket)."""
    if use_libsumo:
        try:
            import libsumo

            return libsumo
        except ImportError:
            pass
    try:
        import traci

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
    "accel": "20", "decel": "20", "emergencyDecel": "20", "minGap": "0", "maxSpeed": repr(ROAD_SPEED),
    "speedFactor": "1", "speedDev": "0", "sigma": "0", "length": repr(VEH_LENGTH),
}


def _attrs(d: dict[str, str]) -> str:
    return " ".join(f'{k}="{v}"' for k, v in d.items())


def write_scenario(workdir: Path, es: EventSet, follower_type: dict[str, str], road_length: float) -> tuple[Path, Path]:
    """Network (one straight road per event, via netconvert from plain XML) and routes (one
    leader-follower pair per event, all departing at t=0 at their recorded initial state)."""
    workdir = Path(workdir)
    N = len(es)
    nodes = ["<nodes>"] + [
        f'  <node id="a{i}" x="0" y="{i * LANE_SPACING}"/><node id="b{i}" x="{road_length}" y="{i * LANE_SPACING}"/>'
        for i in range(N)
    ] + ["</nodes>"]
    edges = ["<edges>"] + [
        f'  <edge id="e{i}" from="a{i}" to="b{i}" numLanes="1" speed="{ROAD_SPEED}"/>' for i in range(N)
    ] + ["</edges>"]
    (workdir / "roads.nod.xml").write_text("\n".join(nodes) + "\n")
    (workdir / "roads.edg.xml").write_text("\n".join(edges) + "\n")
    net = workdir / "roads.net.xml"
    cmd = [str(sumo_tool("netconvert")), "--node-files", str(workdir / "roads.nod.xml"),
           "--edge-files", str(workdir / "roads.edg.xml"), "--no-internal-links", "true",
           "--no-turnarounds", "true", "-o", str(net), "--no-warnings", "true"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0 or not net.is_file():
        raise SumoError(f"netconvert failed: {r.stderr.strip()[-400:]}")
    td = es.td
    gap0, v0, vl0 = td["gap"][:, 0].tolist(), td["v"][:, 0].tolist(), td["v_lead"][:, 0].tolist()
    max_dist = float((td["v_lead"].max(dim=1).values * es.length * 0.1).max())
    if START_POS + max(gap0) + VEH_LENGTH + max_dist * 1.2 > road_length:
        raise SumoError(f"sumo.road_length={road_length} m is too short for these events (need > {max_dist * 1.2:.0f} m)")
    rou = ["<routes>", f'  <vType id="lead" {_attrs(LEAD_VTYPE)}/>', f'  <vType id="follower" {_attrs(follower_type)}/>']
    for i in range(N):
        rou.append(f'  <route id="r{i}" edges="e{i}"/>')
        rou.append(f'  <vehicle id="l{i}" type="lead" route="r{i}" depart="0" departLane="0" '
                   f'departPos="{START_POS + gap0[i] + VEH_LENGTH!r}" departSpeed="{vl0[i]!r}" insertionChecks="none"/>')
        rou.append(f'  <vehicle id="f{i}" type="follower" route="r{i}" depart="0" departLane="0" '
                   f'departPos="{START_POS!r}" departSpeed="{v0[i]!r}" insertionChecks="none"/>')
    rou.append("</routes>")
    routes = workdir / "pairs.rou.xml"
    routes.write_text("\n".join(rou) + "\n")
    return net, routes


@contextmanager
def sumo_simulation(net: Path, routes: Path, dt: float, step_method: str, use_libsumo: bool = True):
    if step_method not in STEP_METHODS:
        raise SumoError(f"sumo.step_method must be one of {STEP_METHODS}, got {step_method!r}")
    S = sumo_backend(use_libsumo)
    args = [str(sumo_tool("sumo")), "-n", str(net), "-r", str(routes), "--step-length", repr(float(dt)),
            "--step-method.ballistic", "true" if step_method == "ballistic" else "false",
            "--begin", "0", "--seed", "0", "--time-to-teleport", "-1", "--collision.action", "none",
            "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true"]
    S.start(args)
    try:
        yield S
    finally:
        S.close()


# --------------------------------------------------------------------------- the co-simulation
# raw state [B, 3] (v, gap, rel) -> acceleration [B], or (acceleration, {flag: bool [B]}) (the safety filter's flags)
Controller = Callable[[torch.Tensor], torch.Tensor]
FLAGS = ("shield_active", "emergency_brake")


@torch.no_grad()
def cosimulate(es: EventSet, env_cfg, idm: IDMParams, step_method: str = "ballistic",
               controller: Optional[Controller] = None, v_floor: float = 0.0, road_length: float = 10000.0,
               use_libsumo: bool = True, progress_every: int = 0, log=print,
               emergency_decel: Optional[float] = None) -> dict[str, torch.Tensor]:
    """Drive every event of ``es`` in one SUMO simulation; returns trajectories in the env's form
    (``v, gap, rel, accel`` [N, T] float64, accel[:, t] applied from t to t+1, ``length`` [N]) and
    ``lead_speed_err`` [N, T] (realised - recorded leader speed).

    ``controller=None``: SUMO's IDM drives the follower (accel = (v' - v)/dt as SUMO realised it).
    Else the follower gets setSpeed(max(v + a dt, ``v_floor``)) with a = controller(state); ``accel`` is
    the realised (v' - v)/dt, as the env records it, and ``accel_cmd`` the command.  As in the env, an event
    ends at its last recorded step or at a collision (gap < 0)."""
    if es.has_lead_jumps:
        raise SumoError("events with lead jumps (cut-ins/cut-outs) are not supported in SUMO co-simulation")
    dt = float(env_cfg.dt)
    N, T = es.td["v"].shape
    length = es.length.clone()
    v_lead = es.td["v_lead"].double()
    v_lead_rows = v_lead.tolist()  # python floats: indexing a tensor per vehicle and step is slow
    out = {k: torch.zeros(N, T, dtype=torch.float64) for k in ("v", "gap", "rel", "accel", "accel_cmd", "lead_speed_err")}
    out_len = torch.ones(N, dtype=torch.long)
    with tempfile.TemporaryDirectory(prefix="eco_sumo_") as tmp:
        net, routes = write_scenario(Path(tmp), es, follower_vtype(idm, env_cfg, emergency_decel), road_length)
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

            def read(idx: list[int]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
                res = S.vehicle.getAllSubscriptionResults()
                st = torch.tensor([[res[ids[i][1]][tc.VAR_SPEED], res[ids[i][1]][tc.VAR_LANEPOSITION],
                                    res[ids[i][0]][tc.VAR_SPEED], res[ids[i][0]][tc.VAR_LANEPOSITION]] for i in idx],
                                  dtype=torch.float64).reshape(-1, 4)
                v, xf, vl, xl = st.unbind(-1)
                return v, xl - VEH_LENGTH - xf, vl

            active = list(range(N))
            v, gap, vl = read(active)
            out["v"][:, 0], out["gap"][:, 0], out["rel"][:, 0] = v, gap, vl - v
            out["lead_speed_err"][:, 0] = vl - v_lead[:, 0]
            t0 = time.perf_counter()
            for t in range(T - 1):
                idx = torch.tensor(active, dtype=torch.long)
                if controller is not None:
                    state = torch.stack([v, gap, vl - v], -1)
                    a_cmd = controller(state)
                    if isinstance(a_cmd, tuple):
                        a_cmd, flags = a_cmd
                        for k, f in flags.items():
                            out.setdefault(k, torch.zeros(N, T, dtype=torch.bool))[idx, t] = f.reshape(-1)
                    a_cmd = a_cmd.double().reshape(-1)
                    v_cmd = (v + a_cmd * dt).clamp_min(v_floor)
                    for i, vc in zip(active, v_cmd.tolist()):
                        S.vehicle.setSpeed(ids[i][1], vc)
                for i in active:
                    S.vehicle.setSpeed(ids[i][0], v_lead_rows[i][t + 1])
                S.simulationStep()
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
                for k, i in enumerate(active):
                    if ended[k]:
                        for vid in ids[i]:
                            S.vehicle.unsubscribe(vid)
                            S.vehicle.remove(vid)
                    else:
                        keep.append(k)
                if not keep:
                    break
                active = [active[k] for k in keep]
                v, gap, vl = v_n[keep], gap_n[keep], vl_n[keep]
                if progress_every and (t + 1) % progress_every == 0:
                    log(f"[eco_torchrl.sumo] {step_method}: step {t + 1}/{T - 1}, {len(active)} pairs driving, "
                        f"{time.perf_counter() - t0:.1f} s")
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
    """A trained policy (raw observation -> action, ``evaluation.load_policy``) as a controller of raw
    states, behind the safety filter when ``safety`` is given (the filter reads the raw state)."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from ..env.safety import shield
    policy = shield(policy, safety, env_cfg)

    def control(state: torch.Tensor) -> torch.Tensor:
        s = state.to(torch.float32)
        td = TensorDict({"observation": s.clone(), "state": s}, batch_size=[s.shape[0]])
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            td = policy(td)
        a = td.get("action").reshape(-1)
        if safety is None:
            return a
        return a, {k: td.get(k).reshape(-1) for k in FLAGS}

    return control


def _fmt(x: float) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else (f"{x:.3g}" if abs(x) < 1e-2 else f"{x:.4f}")


def deviation_table(rows: dict[str, dict]) -> str:
    cols = [("gap_abs_median", "gap med"), ("gap_abs_p99", "gap p99"), ("gap_abs_max", "gap max"),
            ("speed_abs_median", "speed med"), ("speed_abs_p99", "speed p99"), ("speed_abs_max", "speed max")]
    lines = ["| comparison | " + " | ".join(f"{c} ({'m' if k.startswith('gap') else 'm/s'})" for k, c in cols) + " |",
             "|" + "---|" * (len(cols) + 1)]
    for name, d in rows.items():
        lines.append(f"| {name} | " + " | ".join(_fmt(d[k]) for k, _ in cols) + " |")
    return "\n".join(lines) + "\n"


def _prepare(cfg):
    from ..apps import fail
    from ..data import DataError, build_splits

    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    try:
        splits = build_splits(cfg.data)
        es = splits.get(cfg.split)
    except DataError as e:
        fail(str(e))
    print(f"[eco_torchrl.sumo] {splits.describe()}; '{cfg.split}': {len(es)} events, {es.n_steps} steps; "
          f"{sumo_version()}")
    return splits, es


def _methods(cfg, allow_both: bool) -> list[str]:
    from ..apps import fail

    m = str(cfg.sumo.step_method)
    if m == "both" and allow_both:
        return list(STEP_METHODS)
    if m not in STEP_METHODS:
        fail(f"sumo.step_method: must be {'both, ' if allow_both else ''}euler or ballistic, got '{m}'")
    return [m]


def run_idm_check(cfg) -> dict:
    """SUMO's IDM follower against the project's IDM (``evaluation.idm_trajectories``, float64,
    no safety layer) on the same events, for each SUMO position update and both project gap updates."""
    from omegaconf import OmegaConf

    from ..evaluation import evaluate_trajectories, human_trajectories, idm_trajectories

    splits, es = _prepare(cfg)
    p = IDMParams(**cfg.idm)
    project = {}
    for gu in ("trapezoid", "forward"):
        ecfg = OmegaConf.merge(cfg.env, {"gap_update": gu})
        project[gu] = idm_trajectories(es, p, ecfg)
    trajs = {"human": human_trajectories(es, cfg.env.dt), "idm": project[str(cfg.env.gap_update)]}
    deviation, lead_err, timing = {}, {}, {}
    for m in _methods(cfg, allow_both=True):
        t0 = time.perf_counter()
        tr = cosimulate(es, cfg.env, p, m, road_length=cfg.sumo.road_length, use_libsumo=cfg.sumo.use_libsumo,
                        progress_every=cfg.sumo.progress_every, emergency_decel=cfg.sumo.emergency_decel)
        timing[f"idm_sumo_{m}_s"] = round(time.perf_counter() - t0, 2)
        trajs[f"idm (SUMO, {m})"] = tr
        lead_err[m] = _lead_err(tr)
        for gu, pt in project.items():
            deviation[f"SUMO {m} vs project IDM, gap_update={gu}"] = trajectory_deviation(tr, pt)
    result = evaluate_trajectories(trajs, cfg.env, es, splits.data, splits.split, paper_reference=_paper(splits),
                                   safety=False)
    result.update(mode="idm", sumo_version=sumo_version(), deviation=deviation, lead_speed_abs_max=lead_err,
                  matching_gap_update=MATCHING_GAP_UPDATE,
                  sumo_follower_vtype=follower_vtype(p, cfg.env, cfg.sumo.emergency_decel))
    return _finish(cfg, result, timing)


def _paper(splits) -> bool:
    """The events are the paper's 403 test events (table.md then quotes the paper's rows)."""
    return splits.split == "paper" and splits.data.startswith("ngsim")


def _lead_err(tr: dict) -> float:
    T = tr["v"].shape[1]
    mask = valid_mask(tr["length"], T)
    return float(tr["lead_speed_err"].abs()[mask].max())


def run_policy_check(cfg) -> dict:
    """A trained policy (behind the safety filter unless ``safety=none``) inside SUMO against the
    same policy in the project's env, on the same events."""
    from ..apps import fail
    from ..env.safety import safety_params
    from ..evaluation import evaluate_trajectories, human_trajectories
    from ..checkpoint import TrainingError
    from ..evaluation import evaluate_policy, load_policy

    if not cfg.checkpoint:
        fail("checkpoint: policy mode needs checkpoint=<run dir or .pt file>")
    methods = _methods(cfg, allow_both=True)
    try:
        policy, tcfg = load_policy(cfg.checkpoint)
    except TrainingError as e:
        fail(f"checkpoint: {e}")
    if (tcfg.env.a_min, tcfg.env.a_max) != (cfg.env.a_min, cfg.env.a_max):
        print(f"[eco_torchrl.sumo] note: the policy was trained with action bounds [{tcfg.env.a_min}, {tcfg.env.a_max}]")
    splits, es = _prepare(cfg)
    safety = safety_params(cfg.get("safety"))
    t0 = time.perf_counter()
    env_traj = evaluate_policy(policy, es, cfg.env, cfg.reward, safety=safety)
    timing = {"policy_env_s": round(time.perf_counter() - t0, 2)}
    trajs = {"human": human_trajectories(es, cfg.env.dt), "ecofollower (env)": env_traj}
    control = policy_controller(policy, safety, cfg.env)
    v_floor = 0.0 if safety is not None else float(cfg.env.v_min)  # the env's floor, shielded or not
    deviation, lead_err = {}, {}
    for m in methods:
        t0 = time.perf_counter()
        tr = cosimulate(es, cfg.env, IDMParams(**cfg.idm), m, controller=control, v_floor=v_floor,
                        road_length=cfg.sumo.road_length, use_libsumo=cfg.sumo.use_libsumo,
                        progress_every=cfg.sumo.progress_every)
        timing[f"policy_sumo_{m}_s"] = round(time.perf_counter() - t0, 2)
        trajs[f"ecofollower (SUMO, {m})"] = tr
        lead_err[m] = _lead_err(tr)
        deviation[f"policy: SUMO {m} vs env (gap_update={cfg.env.gap_update})"] = trajectory_deviation(tr, env_traj)
    result = evaluate_trajectories(trajs, cfg.env, es, splits.data, splits.split, paper_reference=_paper(splits),
                                   safety=safety is not None)
    result.update(mode="policy", checkpoint=str(cfg.checkpoint), safety=safety is not None,
                  sumo_version=sumo_version(), deviation=deviation, lead_speed_abs_max=lead_err)
    return _finish(cfg, result, timing)


def _finish(cfg, result: dict, timing: dict) -> dict:
    from ..evaluation import markdown_table

    out = Path(cfg.out) if cfg.out else Path("outputs/sumo") / time.strftime("%Y-%m-%d_%H-%M-%S")
    out.mkdir(parents=True, exist_ok=True)
    table = markdown_table(result) + "\nTrajectory deviation (follower, over every state of every event):\n\n"
    table += deviation_table(result["deviation"])
    table += "\nLeader speed, realised in SUMO - recorded, max |error| (m/s): " + ", ".join(
        f"{m}: {e:.2e}" for m, e in result["lead_speed_abs_max"].items()) + "\n"
    (out / "metrics.json").write_text(json.dumps(result, indent=2, allow_nan=True))
    (out / "table.md").write_text(table)
    (out / "timing.json").write_text(json.dumps(timing, indent=2))
    print(table)
    print(f"[eco_torchrl.sumo] wall times (s): {timing}")
    print(f"[eco_torchrl.sumo] wrote {out / 'metrics.json'}, table.md, timing.json")
    sys.stdout.flush()
    return result
