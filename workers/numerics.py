"""One numeric code path on every x86-64 CPU (ALGORITHM.md section 8).

torch's BLAS (MKL) picks its kernels by the CPU's instruction set, so the same seeded training
gave other parameters on an AVX-512 machine than on an AVX2 one. `pin()` caps every library that
chooses kernels at run time to AVX2 (Haswell, 2013; AMD Excavator, 2015: every x86-64 CPU of the
last decade has it), before torch loads:

- ``MKL_CBWR=AVX2``: MKL's conditional numerical reproducibility at its AVX2 path. This is the
  setting that moved the bits on the machines measured (docs/BENCHMARKS.md, "Numeric path").
- ``ATEN_CPU_CAPABILITY=avx2``: torch's own vectorised kernels (elementwise ops, reductions).
- ``ONEDNN_MAX_CPU_ISA=AVX2``: oneDNN's kernels (torch's mkldnn paths).

The pin is set by importing `workers` (its ``__init__`` calls `pin()`), which every process that
trains or evaluates does before it loads torch: Ray workers unpickle `workers` functions, and the
CLI, the benchmarks and the tests import `workers` first. It overrides values the environment
already had (another machine's shell must not choose other bits). ``MINSUB_NUMERICS=native``
turns it off, for a measurement of what it costs; a run records which path it ran on
(`path()`, in the run's ``versions``), and a resume or a reused job on another path warns.

ARM (aarch64) has no MKL: torch uses other kernels there, whose bits differ from x86-64's, and
this pin changes nothing on it; the recorded ``machine`` says so.
"""

from __future__ import annotations

import functools
import os
import platform
import sys
import warnings
from collections.abc import Mapping

PIN: Mapping[str, str] = {
    "MKL_CBWR": "AVX2",
    "ATEN_CPU_CAPABILITY": "avx2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
}
"""The environment variables `pin()` sets, read by MKL, ATen and oneDNN when they load."""
SWITCH = "MINSUB_NUMERICS"
"""``native`` leaves the libraries their own choice (unpinned); anything else pins."""
NATIVE = "native"
COMPARED = ("pin", "cpu_capability", "machine")
"""The parts of `path()` that decide the bits (the CPU's model name, whether it has AVX-512 and
the C library are recorded, not compared)."""


def pinned() -> bool:
    """Whether this process pins (``MINSUB_NUMERICS`` is not ``native``)."""
    return os.environ.get(SWITCH, "").strip().lower() != NATIVE


def pin() -> None:
    """Set `PIN` in this process's environment (inherited by the processes it starts).

    Warns when torch is loaded already with other settings: its libraries may have read them."""
    if not pinned():
        return
    changed = [name for name, value in PIN.items() if os.environ.get(name) != value]
    if not changed:
        return
    if "torch" in sys.modules:
        warnings.warn(
            f"torch was loaded before the numeric pin ({', '.join(changed)}): this process's "
            "results may depend on its CPU; import workers before torch",
            RuntimeWarning,
            stacklevel=2,
        )
    os.environ.update(PIN)


def pin_text() -> str:
    """The pin in force, as one line: ``MKL_CBWR=AVX2 ...``, or ``native``."""
    if not pinned():
        return NATIVE
    return " ".join(f"{name}={os.environ.get(name, '')}" for name in PIN)


@functools.cache
def _cpuinfo() -> dict[str, str]:
    """The first processor's fields of ``/proc/cpuinfo``; empty where there is none."""
    fields: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            for line in info:
                if not line.strip():
                    break
                name, _, value = line.partition(":")
                fields[name.strip()] = value.strip()
    except OSError:
        pass
    return fields


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; the platform's processor string elsewhere)."""
    return _cpuinfo().get("model name") or platform.processor() or "unknown"


def avx512() -> str:
    """``yes`` or ``no``: whether the CPU has AVX-512 (``avx512f`` in ``/proc/cpuinfo``), or
    ``unknown``. A model name such as "AMD EPYC" covers CPUs with and without it, and numpy
    takes other float64 exp and log kernels with it (the MinSub update does not use them)."""
    flags = _cpuinfo().get("flags")
    if flags is None:
        return "unknown"
    return "yes" if "avx512f" in flags.split() else "no"


def libc() -> str:
    """The C library and its version, ``glibc 2.36``, or ``unknown``: the MinSub update's exp and
    log are its functions (`minsub_core._libm`)."""
    name, version = platform.libc_ver()
    return f"{name} {version}" if name else "unknown"


def path() -> dict[str, str]:
    """The numeric code path of this process: the pin, the CPU capability torch dispatches to,
    the machine's architecture, the CPU's model, whether it has AVX-512 (`avx512`) and the C
    library (`libc`). Loads torch (after the pin)."""
    pin()
    import torch

    return {
        "pin": pin_text(),
        "cpu_capability": str(torch.backends.cpu.get_cpu_capability()),
        "machine": platform.machine(),
        "cpu": cpu_model(),
        "avx512": avx512(),
        "libc": libc(),
    }


def difference(recorded: Mapping[str, str] | None, current: Mapping[str, str]) -> str | None:
    """What differs between two `path()`s in the parts that decide the bits, as
    ``pin native -> MKL_CBWR=AVX2 ...; cpu_capability AVX512 -> AVX2``, or None when nothing
    does. A path that was not recorded (a run of an older version) differs in everything."""
    if recorded is None:
        return "the path was not recorded -> " + describe(current)
    changes = [
        f"{part} {recorded.get(part, '?')} -> {current.get(part, '?')}"
        for part in COMPARED
        if recorded.get(part) != current.get(part)
    ]
    return "; ".join(changes) or None


def describe(recorded: Mapping[str, str]) -> str:
    """A path in one line: ``MKL_CBWR=AVX2 ... (AVX2, x86_64, AMD EPYC)``."""
    where = ", ".join(recorded.get(part, "?") for part in ("cpu_capability", "machine", "cpu"))
    return f"{recorded.get('pin', '?')} ({where})"
