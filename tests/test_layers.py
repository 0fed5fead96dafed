"""The package's layering: no module imports one of a higher layer (lazy imports inside functions
count too), and the Hydra schema loads without torchrl."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import eco_torchrl

PKG = Path(eco_torchrl.__file__).resolve().parent

# The intended order, lowest first. A module belongs to the longest prefix listed; every
# ``__main__`` (a ``python -m`` tool) is in the top layer. Within a layer imports are free.
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("params", ("eco_torchrl", "eco_torchrl.params")),  # the plain parameter dataclasses; the root's DT
    ("physics", ("eco_torchrl.physics",)),  # pure tensor functions
    ("config", ("eco_torchrl.config",)),  # the Hydra schema and its value checks
    ("data", ("eco_torchrl.data",)),  # events, loaders, splits, synthetic
    ("env", ("eco_torchrl.env",)),  # the TorchRL env, its policies and the safety filter
    ("controllers", ("eco_torchrl.control", "eco_torchrl.oracle", "eco_torchrl.oracle.problem",
                     "eco_torchrl.oracle.casadi_solver", "eco_torchrl.oracle.torch_solver",
                     "eco_torchrl.sumo", "eco_torchrl.sumo.emissions", "eco_torchrl.stress.scenarios")),
    ("agents", ("eco_torchrl.builders", "eco_torchrl.checkpoint")),  # make_* builders, checkpoints
    ("evaluation", ("eco_torchrl.evaluation", "eco_torchrl.fuel_report", "eco_torchrl.oracle.trajectories")),
    ("training", ("eco_torchrl.training",)),
    ("tools", ("eco_torchrl.apps", "eco_torchrl.calibrate", "eco_torchrl.bench", "eco_torchrl.report",
               "eco_torchrl.sweeps", "eco_torchrl.stress", "eco_torchrl.oracle.run", "eco_torchrl.sumo.cosim")),
]
RANK = {prefix: i for i, (_, prefixes) in enumerate(LAYERS) for prefix in prefixes}


def module_name(path: Path) -> str:
    parts = ("eco_torchrl",) + path.relative_to(PKG).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def layer(mod: str) -> int:
    if mod.endswith(".__main__"):
        return len(LAYERS) - 1
    parts = mod.split(".")
    for n in range(len(parts), 0, -1):
        if ".".join(parts[:n]) in RANK:
            return RANK[".".join(parts[:n])]
    raise AssertionError(f"{mod} is in no layer: add it to LAYERS in tests/test_layers.py")


def imported(mod: str, path: Path) -> set[str]:
    """The eco_torchrl modules ``mod`` imports anywhere in its source (lazy imports included)."""
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "eco_torchrl"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "eco_torchrl":
                continue
            out.add(target)
            out |= {f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in MODULES}  # from . import x
    return out


def test_every_module_has_a_layer():
    assert len(MODULES) > 40
    for mod in MODULES:
        layer(mod)


def test_no_module_imports_a_higher_layer():
    bad = []
    for mod, path in MODULES.items():
        for target in imported(mod, path):
            assert target in MODULES, f"{mod} imports {target}, which does not exist"
            if layer(target) > layer(mod):
                bad.append(f"{mod} ({LAYERS[layer(mod)][0]}) imports {target} ({LAYERS[layer(target)][0]})")
    assert not bad, "\n".join(bad)


def test_layer_check_sees_lazy_and_relative_imports(tmp_path):
    """The parser the layer test relies on: a function-level relative import is found and resolved."""
    f = tmp_path / "m.py"
    f.write_text("def g():\n    from ..training import Trainer\n    from . import idm\n")
    assert imported("eco_torchrl.physics.m", f) == {"eco_torchrl.training", "eco_torchrl.physics",
                                                    "eco_torchrl.physics.idm"}
    assert layer("eco_torchrl.training") > layer("eco_torchrl.evaluation") > layer("eco_torchrl.env")
    assert layer("eco_torchrl.data.__main__") == layer("eco_torchrl.apps") > layer("eco_torchrl.config")


def test_config_imports_without_torchrl():
    code = ("import sys, eco_torchrl.config; "
            "print(' '.join(m for m in ('torchrl', 'tensordict') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       cwd=PKG.parent, check=True)
    assert r.stdout.strip() == "", f"importing eco_torchrl.config loaded {r.stdout.strip()}"
