import os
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
    """Run train.py / evaluate.py in this process (no interpreter start-up); returns the exit code."""
    import runpy

    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    argv = sys.argv
    sys.argv = [script, *args]
    try:
        runpy.run_path(str(ROOT / script), run_name="__main__")
    except SystemExit as e:
        return e.code if isinstance(e.code, int) else 1
    finally:
        sys.argv = argv
        GlobalHydra.instance().clear()
    return 0


def typed_config(name: str = "evaluate", overrides=()):
    """A tool's config as the apps pass it down: composed, checked and converted to its dataclasses."""
    from eco_torchrl.apps.common import checked, typed
    from eco_torchrl.apps.config import compose

    return typed(checked(compose(name, list(overrides))))
