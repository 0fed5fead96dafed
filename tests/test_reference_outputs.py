"""The README's commands (shortened) write the same metrics.json / stress.json as recorded in
tests/golden/reference/ (``tests/golden/reference_outputs.py``): a restructuring changes no number."""

import importlib.util
import json
import math

import pytest
from conftest import ROOT

spec = importlib.util.spec_from_file_location("reference_outputs", ROOT / "tests" / "golden" / "reference_outputs.py")
ref = importlib.util.module_from_spec(spec)
spec.loader.exec_module(ref)


def _diff(a, b, path="", out=None):
    """Every place where ``a`` (now) and ``b`` (recorded) differ; floats to 1e-12 relative. A key only
    ``a`` has is a new output (a feature added since the recording), not a moved number."""
    out = [] if out is None else out
    if isinstance(b, dict) and isinstance(a, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a:
                out.append(f"{path}.{k}: missing now")
            elif k not in b:
                continue
            else:
                _diff(a[k], b[k], f"{path}.{k}", out)
    elif isinstance(b, list) and isinstance(a, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            _diff(x, y, f"{path}[{i}]", out)
    elif isinstance(b, float) or isinstance(a, float):
        if not (isinstance(a, (int, float)) and isinstance(b, (int, float))) or not (
                (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-12, abs=1e-15)):
            out.append(f"{path}: {a!r} now, {b!r} recorded")
    elif a != b:
        out.append(f"{path}: {a!r} now, {b!r} recorded")
    return out


@pytest.mark.slow
def test_readme_commands_write_the_recorded_outputs():
    now = ref.produce()
    bad = []
    for name in ref.COMMANDS:
        recorded = json.loads((ref.REFERENCE / f"{name}.json").read_text())["output"]
        bad += [f"{name}{d}" for d in _diff(now[name], recorded)]
    assert not bad, "\n".join(bad[:40])


def test_diff_sees_a_changed_number():
    assert _diff({"a": [1.0, {"b": 2.0}]}, {"a": [1.0, {"b": 2.0 + 1e-9}]}) == [".a[1].b: 2.0 now, 2.000000001 recorded"]
    assert _diff({"a": 1}, {"a": 1, "c": 2}) == [".c: missing now"]
    assert _diff({"a": 1, "c": 2}, {"a": 1}) == []  # a new output
