"""``python evaluate.py``: every model on the same events (the humans, IDM, a checkpoint, the MPC, an
oracle run, extra IDM rows), metrics.json and table.md in the run dir."""

from __future__ import annotations

from ..control.mpc import mpc_policy
from ..control.oracle.trajectories import oracle_trajectories
from ..data import build_splits, load_all
from ..env.rollout import env_trajectories, model_trajectories
from ..env.safety import filter_params
from ..evaluation.fuel import add_fuel_models, config_error, resolve_fuel_models
from ..evaluation.platoon import add_platoon, string_cars, string_key
from ..evaluation.results import (
    evaluate_trajectories,
    is_paper_reference,
    markdown_table,
    write_outputs,
)
from ..evaluation.trajectories import write_trajectories
from ..params import DataConfig
from ..physics.platoon import humans_behind, parse_pattern
from ..rl.builders import resolve_device
from ..rl.policy import load_policy
from ..stress import generalization as gen
from ..stress.suite import Controller
from .calibrate import load_idm, platoon_driver
from .common import every_kth, fail, reported, run_dir, typed

# the rows of each evaluate.py policy= (the human row is always there: every saving is relative to it)
BASELINES = {
    "all": ["human", "idm"],
    "human": ["human"],
    "idm": ["human", "idm"],
    "checkpoint": ["human", "idm"],
    "mpc": ["human", "idm", "mpc"],
}


def check_fuel_config(cfg) -> None:
    """The fuel and energy models the run will use, checked before anything runs (one error line)."""
    if (err := config_error(cfg.fuel_models, cfg.reward.fuel_model)) is not None:
        fail(err)
    if cfg.generalization and cfg.generalization_suite.energy_models:
        with reported("generalization_suite.energy_models"):
            resolve_fuel_models(cfg.generalization_suite.energy_models)


def baseline_trajectories(cfg, es, baselines: list[str], idm_extra=()) -> tuple[dict, dict]:
    """(trajectories by row name, the MPC's counts) of the baselines (``mpc`` among them: ``cfg.mpc``) and
    the IDM of each ``idm_extra`` config (a conf/idm name or a .yaml path) over ``es``: what
    ``compare_models`` drives besides the policy (a population's members share them: their rows do not
    depend on the reward weights, only on the motion)."""
    safety = filter_params(cfg.safety)
    mpc = None
    if "mpc" in baselines:  # built first: a bad mpc config fails before anything runs
        mpc = mpc_policy(cfg.mpc, cfg.env, es)
        mpc.progress_every = 100
    trajs = {
        name: model_trajectories(name, es, cfg.env, cfg.reward, cfg.idm, safety=safety)
        for name in baselines
        if name != "mpc"
    }
    extra = {}
    if mpc is not None:
        trajs[cfg.mpc.name] = env_trajectories(es, mpc, cfg.env, cfg.reward, safety=safety)
        extra[cfg.mpc.name] = mpc.summary(trajs[cfg.mpc.name]["length"])
    for name in idm_extra:  # e.g. the IDM calibrated here (python -m eco_torchrl.calibrate)
        with reported("idm_extra"):
            p = load_idm(str(name))
        trajs[f"idm:{name}"] = model_trajectories("idm", es, cfg.env, cfg.reward, p, safety=safety)
    return trajs, extra


def compare_models(
    cfg,
    splits,
    es,
    baselines: list[str],
    checkpoint=None,
    subset: str = "test",
    idm_extra=(),
    oracle: str | None = None,
    driven: tuple[dict, dict] | None = None,
    trajectories_to=None,
) -> dict:
    """Drive the baselines (``mpc`` among them: ``cfg.mpc``), the IDM of each ``idm_extra`` config (a
    conf/idm name or a .yaml path), the policy in ``checkpoint`` (as ``ecofollower``) and the ``oracle``
    run's plans through the same batched env over ``es``; the result has metrics.json's shape. ``cfg``: the
    typed config of train.py or evaluate.py. The human row replays the recorded accelerations. ``driven``:
    ``baseline_trajectories`` of the same baselines, already driven (not driven again). ``trajectories_to``:
    a path for ``trajectories.npz`` (every row's trajectories, and the string's: ``evaluation/trajectories.py``)."""
    safety = filter_params(cfg.safety)
    trajs, extra = driven if driven is not None else baseline_trajectories(cfg, es, baselines, idm_extra)
    if driven is not None and len(trajs) != len(baselines) + len(idm_extra):
        raise ValueError(
            f"compare_models: driven holds {sorted(trajs)}, not the rows of {baselines} + {list(idm_extra)}"
        )
    trajs = dict(trajs)  # (the policy's and the oracle's rows join a copy: driven ones are shared)
    policy = None
    if checkpoint:
        with reported():
            policy, trained = load_policy(checkpoint)
            policy.to(resolve_device(getattr(cfg, "device", "cpu")))  # its env runs where its weights are
        if (trained.env.a_min, trained.env.a_max) != (cfg.env.a_min, cfg.env.a_max):
            print(
                f"[eco_torchrl] note: the policy was trained with action bounds [{trained.env.a_min}, {trained.env.a_max}]"
            )
        trajs["ecofollower"] = model_trajectories("ecofollower", es, cfg.env, cfg.reward, safety=safety, policy=policy)
    if oracle:  # a fuel-optimal oracle run (python -m eco_torchrl.oracle), replayed through the env
        with reported("oracle"):
            trajs["oracle"] = oracle_trajectories(oracle, es, cfg.env, cfg.reward, string_key(cfg.platoon))
    result = evaluate_trajectories(
        trajs,
        cfg.env,
        es,
        splits.data,
        splits.split,
        paper_reference=is_paper_reference(splits.split, splits.data, subset),
        safety=safety is not None,
    )
    for name, counts in extra.items():
        result["models"][name].update(counts)
    names = resolve_fuel_models(cfg.fuel_models)
    result = add_fuel_models(result, trajs, names, cfg.env)
    cars = None
    if len(parse_pattern(cfg.platoon.pattern)) > 1:  # a string behind the leader (platoon.pattern='av human*5')
        driver = platoon_driver(cfg.platoon)
        cars = string_cars(trajs, es, cfg.platoon, driver, cfg.env, model_drives(cfg, trajs, policy, safety))
        result = add_platoon(result, cars, es, cfg.platoon, cfg.env, names)
    if trajectories_to is not None:
        write_trajectories(trajectories_to, trajs, es, float(cfg.env.dt), cars)
    return result


def model_drives(cfg, trajs: dict, policy, safety) -> dict:
    """Each row's model as a function of the events it drives (a controlled car inside a string drives
    behind the car ahead of it: ``evaluation.platoon.drive_string``); None for a replay (the human row
    is the baseline's, an oracle's plan is for the recorded leader only). ``cfg``: any app's typed config
    with env, reward and idm (and mpc, where an MPC row can be among ``trajs``)."""
    drives = {}
    mpc = getattr(cfg, "mpc", None)
    for row in trajs:
        if row == "idm":
            drives[row] = lambda e: model_trajectories("idm", e, cfg.env, cfg.reward, cfg.idm, safety=safety)
        elif row.startswith("idm:"):
            p = load_idm(row[4:])
            drives[row] = lambda e, p=p: model_trajectories("idm", e, cfg.env, cfg.reward, p, safety=safety)
        elif mpc is not None and row == mpc.name:
            drives[row] = lambda e: env_trajectories(
                e, mpc_policy(cfg.mpc, cfg.env, e), cfg.env, cfg.reward, safety=safety
            )
        elif row == "ecofollower" and policy is not None:
            drives[row] = lambda e: model_trajectories(
                "ecofollower", e, cfg.env, cfg.reward, safety=safety, policy=policy
            )
        else:
            drives[row] = None
    return drives


def generalization(cfg, checkpoint, data_label: str, es) -> dict:
    """The generalization block of the policy in ``checkpoint`` (as ``ecofollower``) against IDM
    (``cfg.idm``), behind ``cfg.safety``: the stress families of ``cfg.generalization_suite``, the
    embedded synthetic set's test split (unless the data is that set) and ``es`` (named ``data_label``)."""
    return member_generalization(cfg, [checkpoint], [cfg.reward], data_label, es)[0]


def member_generalization(cfg, checkpoints: list, rewards: list, data_label: str, es) -> list[dict]:
    """``generalization`` of each policy of ``checkpoints`` (a population's members, each with its reward
    of ``rewards``), all driven in one env batch per set and IDM once: one block per checkpoint."""
    g = cfg.generalization_suite
    extra = {}
    if g.synthetic and cfg.data.source != "synthetic":
        extra["synthetic test"] = build_splits(DataConfig()).test
    extra[data_label] = es
    with reported("checkpoint"):
        policy = Controller.of_checkpoints(list(checkpoints))
    with reported("generalization_suite"):
        sets = gen.scenario_sets(g, cfg.env, extra)
    string = None
    with reported("platoon.pattern"):  # (the stress sets take strings led by one controlled car)
        k = humans_behind(cfg.platoon.pattern)
    if k:  # the drivers behind the policy and IDM in every set
        string = (cfg.platoon, platoon_driver(cfg.platoon))
    return gen.member_reports(
        "ecofollower",
        policy,
        Controller("idm", idm=cfg.idm),
        sets,
        cfg.env,
        list(rewards),
        filter_params(cfg.safety),
        g,
        string=string,
    )


def run_evaluation(cfg) -> dict:
    cfg = typed(cfg)
    check_fuel_config(cfg)
    if cfg.generalization and not cfg.checkpoint:  # before anything runs
        fail("generalization=true needs checkpoint=<run dir or .pt file> (the policy it reports on)")
    with reported():  # split=all: every event of the data, no split made (a file of one event works)
        splits = load_all(cfg.data) if cfg.split == "all" else build_splits(cfg.data)
        es, subset = every_kth(splits.get(cfg.split), cfg.split, cfg.every)
    print(f"[eco_torchrl] {splits.describe()}; evaluating on '{subset}' ({len(es)} events)")
    result = compare_models(
        cfg,
        splits,
        es,
        BASELINES[cfg.policy],
        cfg.checkpoint,
        subset=subset,
        idm_extra=cfg.idm_extra,
        oracle=cfg.oracle,
        trajectories_to=run_dir() / "trajectories.npz" if cfg.save_trajectories else None,
    )
    if cfg.checkpoint:
        result["checkpoint"] = str(cfg.checkpoint)
    if cfg.every > 1:
        result["sample"] = {"every": cfg.every, "of_events": len(splits.get(cfg.split)), "label": subset}
    if cfg.generalization:
        result["generalization"] = generalization(cfg, cfg.checkpoint, f"{cfg.data.source} {cfg.split}", es)
    path = write_outputs(
        run_dir(), result, gen.markdown(result["generalization"]) if "generalization" in result else ""
    )
    print(markdown_table(result))
    print(f"[eco_torchrl] wrote {path} and table.md")
    return result
