"""The reference of every config key, generated from the dataclasses: each key's type, default, bounds or
choices and meaning (the comment beside or above its field, the one home of what a key means).

``python -m eco_torchrl.reference`` writes it as docs/reference/config.md (a test fails when that page is
out of date); ``python train.py --help`` (and every Hydra app's) prints one tool's keys as text."""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import io
import math
import sys
import textwrap
import tokenize
import typing
from pathlib import Path

from .config import CONF_DIR, SCHEMAS

PAGE = Path(__file__).resolve().parents[2] / "docs" / "reference" / "config.md"
_OPS = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}


@functools.cache
def meanings(cls) -> dict[str, str]:
    """Each field of ``cls`` (and of its bases) and its comment: the one on its line, after the full-line
    comments right above it."""
    out: dict[str, str] = {}
    for c in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(c) or c is object:
            continue
        src = textwrap.dedent(inspect.getsource(c))
        comments = {
            t.start[0]: (t.string.lstrip("# ").rstrip(), t.line.strip().startswith("#"))
            for t in tokenize.generate_tokens(io.StringIO(src).readline)
            if t.type == tokenize.COMMENT
        }
        for node in ast.parse(src).body[0].body:
            if not isinstance(node, ast.AnnAssign) or not isinstance(node.target, ast.Name):
                continue
            above, line = [], node.lineno - 1
            while comments.get(line, ("", False))[1]:
                above.insert(0, comments[line][0])
                line -= 1
            own = [comments[n][0] for n in range(node.lineno, node.end_lineno + 1) if n in comments]
            out[node.target.id] = " ".join(above + own)
    return out


def _describe(t) -> tuple[str, list[str]]:
    """(type name, constraints) of an annotated field type."""
    rules: list[str] = []
    origin, args = typing.get_origin(t), typing.get_args(t)
    if origin is typing.Annotated:
        name, inner = _describe(args[0])
        for m in args[1:]:
            bounds = [f"{_OPS[k]} {getattr(m, k)}" for k in _OPS if getattr(m, k, None) is not None]
            rules += bounds or (["non-empty"] if type(m).__name__ == "MinLen" else [repr(m)])
        return name, inner + rules
    if origin is typing.Union and type(None) in args:
        name, inner = _describe(next(a for a in args if a is not type(None)))
        return f"{name} or null", inner
    if origin in (list, typing.List):
        name, inner = _describe(args[0]) if args else ("any", [])
        return f"list of {name}", [f"each {r}" for r in inner]
    if origin in (dict, typing.Dict):
        return f"mapping to {_describe(args[1])[0]}", []
    return {float: "number", int: "integer", bool: "flag", str: "text"}.get(t, getattr(t, "__name__", str(t))), []


def _value(v) -> str:
    if isinstance(v, float) and math.isinf(v):
        return ".inf" if v > 0 else "-.inf"
    if isinstance(v, list):
        return str(v).replace("'", "")
    return (
        "null"
        if v is None
        else (v or "''")
        if isinstance(v, str)
        else str(v).lower()
        if isinstance(v, bool)
        else str(v)
    )


def rows(cls, prefix: str = ""):
    """(key, type, default, constraints, meaning) of every key of ``cls``, its groups' keys after its own;
    a group is (key, the group's dataclass)."""
    hints = typing.get_type_hints(cls, include_extras=True)
    default = cls()
    groups = []
    for f in dataclasses.fields(cls):
        v = getattr(default, f.name)
        if dataclasses.is_dataclass(v):
            groups.append((f.name, type(v)))
            continue
        kind, rules = _describe(hints[f.name])
        yield prefix + f.name, kind, _value(v), ", ".join(rules), meanings(cls).get(f.name, "")
    for name, sub in groups:
        yield prefix + name, sub


def _table(items) -> list[str]:
    out = ["| key | type | default | constraints | meaning |", "|---|---|---|---|---|"]
    for key, kind, value, rules, meaning in items:
        cells = [f"`{key}`", kind, f"`{value}`", rules, meaning]
        out.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return out


def options() -> dict[str, list[str]]:
    """Each config group of conf/ and its options (``agent=td3``)."""
    return {d.name: sorted(p.stem for p in d.glob("*.yaml")) for d in sorted(Path(CONF_DIR).iterdir()) if d.is_dir()}


def page() -> str:
    """docs/reference/config.md: each tool's own keys, then every group once."""
    lines = [
        "# Config reference",
        "",
        "Every key of every tool, generated from the dataclasses by `python -m eco_torchrl.reference`",
        "(`eco_torchrl/params.py`, `eco_torchrl/apps/config.py`, `eco_torchrl/physics/reward.py`): do not edit",
        "by hand; a test fails when this page is out of date. Set a key on the command line",
        "(`python train.py agent.lr_actor=3e-4`), choose a group's option (`agent=td3`, from `conf/<group>/`),",
        "or see one tool's keys with `python train.py --help`. A bad key or value stops the tool before it",
        "runs with one line, `error: <key>: <why>`, and exit code 2.",
        "",
        "Group options: " + "; ".join(f"`{g}`: {', '.join(o)}" for g, o in options().items()) + ".",
        "",
    ]
    groups: dict[str, type] = {}
    for tool, schema in SCHEMAS.items():
        cmd = {"config": "python train.py", "evaluate": "python evaluate.py"}.get(tool, f"python -m eco_torchrl.{tool}")
        own = [r for r in rows(schema) if len(r) == 5]
        subs = [r for r in rows(schema) if len(r) == 2]
        lines += [f"## `{cmd}`", "", "Groups: " + ", ".join(f"[`{k}`](#{k})" for k, _ in subs) + ".", ""]
        lines += _table(own) + [""]
        for key, cls in subs:
            if groups.setdefault(key, cls) is not cls:
                raise ValueError(f"group {key}: two dataclasses ({groups[key].__name__}, {cls.__name__})")
    for key, cls in sorted(groups.items()):
        lines += [f"## {key}", "", f"`{cls.__module__}.{cls.__name__}`", ""] + _table(_flat(cls, key + ".")) + [""]
    return "\n".join(lines)


def _flat(cls, prefix: str):
    for r in rows(cls, prefix):
        yield from (_flat(r[1], r[0] + ".") if len(r) == 2 else [r])


def text(tool: str) -> str:
    """One tool's keys as plain text (``--help``)."""
    out = ["Config groups (group=option): " + "; ".join(f"{g}: {', '.join(o)}" for g, o in options().items()), ""]
    for key, kind, value, rules, meaning in _flat(SCHEMAS[tool], ""):
        out.append(f"  {key}={value}  ({kind}{'; ' + rules if rules else ''})")
        if meaning:
            out += textwrap.wrap(meaning, 100, initial_indent="      ", subsequent_indent="      ")
    return "\n".join(out)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] in (["-h"], ["--help"]):
        print(__doc__)
        return 0
    out = Path(argv[0]) if argv else PAGE
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(page() + "\n")
    print(f"wrote {out}")
    return 0
