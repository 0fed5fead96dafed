"""How closely a number recomputed now must match one recorded in ``tests/golden/``: the one home of
the suite's cross-machine tolerances (docs/testing.md, "Numbers across machines").

Two runs give bit-identical floats only when they perform the same operations in the same order:
the same torch and numpy builds, the same kernels chosen for the CPU (torch's ATen dispatch,
MKL's and numpy's own), and the same thread count (a parallel reduction splits its sum by thread).
IEEE 754 then fixes every result, so a rerun under the same ``arithmetic()`` as a recording is
compared exactly (``SAME_ARITHMETIC``): a restructuring that changes no number must change no digit.

Under any other arithmetic (another CPU, another thread count), the kernels that may differ are
the transcendental ones (exp, log, pow, tanh: SLEEF's 1-ulp variants, glibc, Arm's libraries, each
within 1 ulp of the exact value, so two of them differ by at most ``KERNEL_ULPS`` = 2 ulp) and the
order of float32 reductions. Elementwise +, -, *, / and sqrt are exact-rounded everywhere and
identical. ``float32_chain(n)`` is the first-order bound on a value downstream of ``n`` dependent
float32 operations (simulation steps, optimiser updates) that each add at most 2 ulp of relative
difference, and that pass earlier differences on without amplifying them: a stable closed loop
(a controller that is not chaotic) and a short training satisfy it. A long training does not (it
amplifies a 1-ulp difference up to the seed-to-seed spread), and no test compares one across
machines: the README's numbers from a 3000-episode run are exact only on the machine that made them.

``tests/test_reference_outputs.py`` and ``tests/test_safety.py`` check this model here: they rerun
their recorded commands under another ATen kernel set and another thread count
(``other_arithmetic_env``) and require the cross-machine tolerance to hold.
"""

from __future__ import annotations

import hashlib
import math
import os
import platform
import tempfile
from typing import NamedTuple

U32 = 2.0**-24  # unit roundoff of float32 (half an ulp at 1.0)
ULP32 = 2.0**-23  # one float32 ulp at 1.0, relative
U64 = 2.0**-53
KERNEL_ULPS = 2  # two implementations of one transcendental function, each within 1 ulp: at most 2 ulp apart


class Tolerance(NamedTuple):
    rel: float
    abs: float
    why: str

    def holds(self, now: float, recorded: float) -> bool:
        if math.isnan(now) or math.isnan(recorded):
            return math.isnan(now) and math.isnan(recorded)
        if math.isinf(now) or math.isinf(recorded):
            return now == recorded
        return abs(now - recorded) <= max(self.rel * abs(recorded), self.abs)


# The same arithmetic: float64 sums over at most 10^4 terms whose order Python's own containers fix
# (n * u64 = 1.1e-12 at n = 10^4); in practice the rerun is bit-identical.
SAME_ARITHMETIC = Tolerance(rel=1e-12, abs=1e-15, why="same arithmetic: bit-identical up to float64 summation order")


def float64_sum(n: int) -> Tolerance:
    """A float64 sum of ``n`` float64 terms in another order: |error| <= (n - 1) u64 sum|x| (Higham)."""
    r = max(n, 1) * U64
    return Tolerance(rel=r, abs=r, why=f"float64 sum of {n} terms reordered")


def float32_chain(n: int, scale: float = 1.0) -> Tolerance:
    """A value downstream of ``n`` dependent float32 operations, each contributing at most
    ``KERNEL_ULPS`` ulp of relative difference between two machines, added up without amplification.
    ``abs`` floors the bound for a value that crosses zero, relative to the quantity's ``scale``
    (100 for a percentage of a quantity of order 1)."""
    r = KERNEL_ULPS * ULP32 * max(n, 1)
    return Tolerance(rel=r, abs=r * scale, why=f"float32: {KERNEL_ULPS} ulp x {n} dependent steps")


def longest_event_steps() -> int:
    """Steps of the longest event a test command drives: the stress suite's longest family (600 s),
    longer than any synthetic or NGSIM event, and among the training's validation scenarios."""
    from eco_torchrl.data.scenarios import FAMILIES
    from eco_torchrl.params import EnvConfig

    return max(round(f.duration_s / EnvConfig().dt) + 1 for f in FAMILIES.values())


def arithmetic() -> dict:
    """What decides the order and the kernels of every float operation of a run started from here."""
    import numpy
    import torch

    cpu, flags = platform.processor() or "", ""
    try:
        with open("/proc/cpuinfo") as f:
            info = dict(ln.split(":", 1) for ln in f.read().split("\n\n")[0].splitlines() if ":" in ln)
        info = {k.strip(): v.strip() for k, v in info.items()}
        cpu = info.get("model name", cpu)
        # a VM's model name can be generic ("Intel(R) Xeon(R) Processor"), and MKL's and oneDNN's dispatch
        # read CPUID features beyond ATen's capability: the family, model, stepping (Arm's implementer,
        # part, variant) and feature set tell the microarchitecture apart
        ident = " ".join(
            info.get(k, "")
            for k in ("vendor_id", "cpu family", "model", "stepping", "CPU implementer", "CPU part", "CPU variant")
        )
        feats = " ".join(sorted(set((info.get("flags") or info.get("Features", "")).split())))
        flags = hashlib.sha256(f"{ident}|{feats}".encode()).hexdigest()[:16] if ident.strip() or feats else ""
    except OSError:
        pass
    overrides = {
        k: os.environ[k]
        for k in ("ATEN_CPU_CAPABILITY", "MKL_CBWR", "MKL_ENABLE_INSTRUCTIONS", "NPY_DISABLE_CPU_FEATURES")
        if k in os.environ
    }
    return {
        "torch": torch.__version__,
        "numpy": numpy.__version__,
        "machine": platform.machine(),
        "cpu": cpu,
        "cpu_id": flags,
        "libc": "-".join(platform.libc_ver()),  # glibc's libm: numpy's float64 transcendental functions
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "threads": torch.get_num_threads(),
        "overrides": overrides,
    }


def same_arithmetic(recorded: dict | None, now: dict | None = None) -> bool:
    return recorded is not None and recorded == (now or arithmetic())


def other_arithmetic_env(base: dict | None = None) -> dict:
    """An environment for a child process whose arithmetic differs from this one's: ATen's next lower
    kernel set (AVX-512 -> AVX2 -> scalar; on a CPU with none lower, the same) and another torch
    thread count (1 <-> 2). The cheap stand-in for another CPU: it changes the transcendental kernels
    and the reduction widths the way another vendor's CPU does (AVX2 here gives the numbers an AMD
    EPYC gave to the last digit)."""
    import torch

    env = dict(os.environ if base is None else base)
    lower = {"AVX512": "avx2", "AVX2": "default"}.get(torch.backends.cpu.get_cpu_capability())
    if lower:
        env["ATEN_CPU_CAPABILITY"] = lower
    env["OMP_NUM_THREADS"] = "2" if torch.get_num_threads() == 1 else "1"
    # kernels torch.compile builds under another kernel set stay out of this machine's shared cache: a stale
    # entry of another ISA crashed a later compiled run here (Inductor's cache is per user, in /tmp)
    env["TORCHINDUCTOR_CACHE_DIR"] = tempfile.mkdtemp(prefix="eco_inductor_other_")
    return env


def diff(now, recorded, tol: Tolerance, path: str = "", out: list | None = None) -> list[str]:
    """Every place where ``now`` and ``recorded`` (JSON values) differ: floats beyond ``tol`` (scaled
    by 100 for a key ending in ``_pct``), anything else (integers, counts, strings, structure)
    exactly. A key only ``now`` has is a new output (a feature added since the recording)."""
    out = [] if out is None else out
    if isinstance(recorded, dict) and isinstance(now, dict):
        for k in sorted(set(now) | set(recorded)):
            if k not in now:
                out.append(f"{path}.{k}: missing now")
            elif k in recorded:
                diff(now[k], recorded[k], tol, f"{path}.{k}", out)
    elif isinstance(recorded, list) and isinstance(now, list) and len(now) == len(recorded):
        for i, (x, y) in enumerate(zip(now, recorded)):
            diff(x, y, tol, f"{path}[{i}]", out)
    elif isinstance(recorded, float) or isinstance(now, float):
        t = tol._replace(abs=tol.abs * 100) if path.endswith("_pct") else tol
        numbers = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in (now, recorded))
        if not numbers or not t.holds(float(now), float(recorded)):
            out.append(f"{path}: {now!r} now, {recorded!r} recorded ({tol.why})")
    elif now != recorded:
        out.append(f"{path}: {now!r} now, {recorded!r} recorded")
    return out
