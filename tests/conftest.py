import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
DATA_DIR = Path(os.environ.get("ECO_TORCHRL_DATA") or (ROOT.parent / "shared" / "data" / "ngsim"))

torch.set_flush_denormal(True)


def _have_data() -> bool:
    return (DATA_DIR / "zhu2020_testSet.mat").is_file()


needs_data = pytest.mark.skipif(
    not _have_data(), reason=f"real NGSIM data not found at {DATA_DIR} (set ECO_TORCHRL_DATA)"
)


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not _have_data():
        pytest.skip(f"real NGSIM data not found at {DATA_DIR} (set ECO_TORCHRL_DATA)")
    return DATA_DIR


@pytest.fixture(scope="session")
def ngsim_pools(data_dir):
    from eco_torchrl.data import load_ngsim_dir

    return load_ngsim_dir(data_dir)


@pytest.fixture(scope="session")
def synthetic_events():
    from eco_torchrl.data import generate_synthetic

    return generate_synthetic(60, seed=3)


def run_app(script: str, *args: str) -> int:
    """Run train.py / evaluate.py, or ``-m eco_torchrl.<tool>``, in this process (no interpreter start-up);
    returns the exit code."""
    import runpy

    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    argv = sys.argv
    module = script[3:] if script.startswith("-m ") else None
    sys.argv = [module or script, *args]
    try:
        if module:
            runpy.run_module(module, run_name="__main__", alter_sys=True)
        else:
            runpy.run_path(str(ROOT / script), run_name="__main__")
    except SystemExit as e:
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        sys.argv = argv
        GlobalHydra.instance().clear()
    return 0


# a training run of a few seconds: small batches and networks, no logger, no validation scenarios
SMALL = [
    "data.n_events=40",
    "env.num_envs=8",
    "agent.frames_per_batch=80",
    "agent.updates_per_batch=4",
    "agent.batch_size=32",
    "agent.warmup_frames=80",
    "agent.critic_hidden=[32,32]",
    "agent.actor_hidden=[32,32]",
    "logger=none",
    "logger.progress=false",
    "val_stress.n_per_family=0",
    "threads=1",
]


def typed_config(name: str = "evaluate", overrides=()):
    """A tool's config as the apps pass it down: composed, checked and converted to its dataclasses."""
    from eco_torchrl.apps.common import typed
    from eco_torchrl.apps.config import compose

    return typed(compose(name, list(overrides)))


# ---------------------------------------------------------------- the short training command, and its run shared
# The generalization report after training, small (its full size is the default: docs/generalization.md); two
# families of 60 s scenarios: the report's cost is the longest scenario's steps.
GEN_FAST = ["generalization_suite.n_per_family=2", "generalization_suite.families=[hard_brake,cut_in]"]
# train.py at the smallest size that still trains, validates twice, checkpoints and evaluates (about 20 s):
# the validation's stress scenarios and the test table's fuel models cut to what no test of this command
# reads (their own tests: test_validation_stress_scenarios_are_in_every_validation_row, test_fuel_models.py)
FAST = [
    "data.n_events=80",
    "episodes=40",
    "eval_interval=20",
    "agent.warmup_frames=1000",
    "agent.frames_per_batch=320",
    "agent.updates_per_batch=8",
    "agent.batch_size=64",
    "env.num_envs=32",
    "logger=csv",
    "logger.progress=false",
    "threads=1",
    "agent.compile=false",  # compilation (the default) is tested in test_agents.py
    "val_stress.n_per_family=2",
    "val_stress.max_s=20",
    "fuel_models=[vt_micro]",
    *GEN_FAST,
]
# for a test of FAST that reads no generalization report (its own tests: every_training_run_reports_its_generalization,
# test_population.py, test_generalization.py): the report is half of a FAST run's time
NO_GEN = "generalization=false"


def train(run_dir, *extra, check=True, **kw):
    """``python train.py FAST hydra.run.dir=<run_dir> *extra`` in a new process, as a user runs it."""
    p = subprocess.run(
        [sys.executable, "train.py", *FAST, f"hydra.run.dir={run_dir}", *extra],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        **kw,
    )
    if check and p.returncode != 0:
        raise AssertionError(f"train.py failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    return p


def resume(run_dir, *extra, check=True):
    """``train.py resume=<run_dir>``: nothing else may be given but episodes= (and hydra.*)."""
    p = subprocess.run(
        [sys.executable, "train.py", f"resume={run_dir}", *extra], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    if check and p.returncode != 0:
        raise AssertionError(f"train.py resume failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    return p


def built_once(tmp_path_factory, name: str, build) -> tuple[Path, dict]:
    """``build(dir)`` run once per test session, whatever the number of pytest-xdist workers: the first
    worker to ask builds it under a file lock while the others wait, and every later ask reads the same
    directory. ``build`` returns a JSON-able dict (kept beside the directory). The directory is shared:
    a test reads it, and copies it to change it. A build that failed fails every test that asks for it,
    with its first error, instead of being retried by each."""
    from filelock import FileLock

    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # the session's directory, above each worker's own
    target = root / "shared" / name
    target.parent.mkdir(parents=True, exist_ok=True)
    result, failed = target.with_name(name + ".json"), target.with_name(name + ".failed")
    with FileLock(str(target) + ".lock"):
        if failed.exists():
            pytest.fail(f"the shared {name} failed to build (in another test): {failed.read_text()[-3000:]}")
        if not result.exists():
            shutil.rmtree(target, ignore_errors=True)
            target.mkdir()
            try:
                out = build(target)
            except BaseException as e:
                failed.write_text(f"{type(e).__name__}: {e}")
                raise
            result.write_text(json.dumps(out))
    return target, json.loads(result.read_text())


@pytest.fixture(scope="session")
def trained_run(tmp_path_factory):
    """One ``train.py FAST`` run for the session (its run dir and the command's output), read by every test
    of a finished training run: outputs, checkpoints, resuming, evaluation, old checkpoint formats."""

    def build(d):
        p = train(d)
        return {"stdout": p.stdout, "stderr": p.stderr}

    d, out = built_once(tmp_path_factory, "trained_run", build)
    return d, subprocess.CompletedProcess([], 0, out["stdout"], out["stderr"])


def pytest_collection_modifyitems(config, items):
    """The slow tests first, each group in its collection order: on pytest-xdist's workers the long runs start
    at once and the short tests fill the gaps at the end, instead of one long run left for the last minute."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


# ---------------------------------------------------------------- offline wandb runs, read back
def wandb_runs(root) -> list[dict]:
    """Every offline wandb run under ``root`` (``**/wandb/offline-run-*/run-*.wandb``), read back from its
    transaction log (the LevelDB log format wandb writes: 32 KiB blocks of records, each a 7-byte header
    of checksum, length and kind, FULL=1 or FIRST=2 / MIDDLE=3 / LAST=4, holding a ``Record`` protobuf):
    [{"dir", "group", "name", "config": {key: value}, "history": [{key: value}, ...]}]."""
    import struct

    from wandb.proto import wandb_internal_pb2 as pb

    runs = []
    for f in sorted(Path(root).glob("**/wandb/offline-run-*/run-*.wandb")):
        data = f.read_bytes()
        assert data[:4] == b":W&B", f
        pos, buf, run = 7, b"", {"dir": f.parent, "config": {}, "history": []}
        while pos + 7 <= len(data):
            left = 32768 - pos % 32768
            _crc, n, kind = struct.unpack("<IHB", data[pos : pos + 7])
            if left < 7 or (n == 0 and kind == 0):  # a block's padding
                pos += left
                continue
            chunk, pos = data[pos + 7 : pos + 7 + n], pos + 7 + n
            buf = chunk if kind in (1, 2) else buf + chunk
            if kind not in (1, 4):
                continue
            r = pb.Record()
            r.ParseFromString(buf)
            which = r.WhichOneof("record_type")
            if which == "run":
                run.update(group=r.run.run_group, name=r.run.display_name)
                run["config"].update({i.key: json.loads(i.value_json) for i in r.run.config.update})
            elif which == "config":
                run["config"].update({i.key: json.loads(i.value_json) for i in r.config.update})
            elif which == "history":
                run["history"].append(
                    {"/".join(i.nested_key) or i.key: json.loads(i.value_json) for i in r.history.item}
                )
        runs.append(run)
    return runs
