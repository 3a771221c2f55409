"""The numeric pin (`workers.numerics`): the same bytes whatever the host's MKL setting."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from workers import numerics

ROOT = Path(__file__).resolve().parents[2]

TRAIN = """
import workers  # the pin, before torch loads
from workers.model_bytes import parameters_hash
from workers.training import TrainSpec, train
spec = TrainSpec("minsub/CursorPointing-v0", {}, seed=3, timesteps=256)
print(parameters_hash(train(spec).model))
"""


def _trained_hash(host: dict[str, str]) -> subprocess.Popen[str]:
    """A tiny seeded PPO in a fresh process whose environment starts with `host`."""
    env = {k: v for k, v in os.environ.items() if k not in (*numerics.PIN, numerics.SWITCH)}
    return subprocess.Popen(
        [sys.executable, "-c", TRAIN],
        cwd=ROOT,
        env=env | host,
        stdout=subprocess.PIPE,
        text=True,
    )


def _hashes(hosts: list[dict[str, str]]) -> list[str]:
    started = [_trained_hash(host) for host in hosts]
    outputs = [p.communicate(timeout=300)[0] for p in started]
    assert all(p.returncode == 0 for p in started)
    return [out.strip().splitlines()[-1] for out in outputs]


@pytest.mark.slow
@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="MKL is x86-64 only")
def test_the_pin_gives_the_same_bytes_under_other_host_settings() -> None:
    """Two hosts preset MKL's code path differently (SSE2-only COMPATIBLE against MKL's own
    choice, AVX2 or AVX-512 on the CPUs of the last decade): unpinned they train other models,
    pinned the same one."""
    native = {numerics.SWITCH: numerics.NATIVE}
    unpinned = _hashes([native | {"MKL_CBWR": "COMPATIBLE"}, native])
    pinned = _hashes([{"MKL_CBWR": "COMPATIBLE"}, {}])
    assert unpinned[0] != unpinned[1], "the host settings did not change the bits unpinned"
    assert pinned[0] == pinned[1]


def test_pin_overrides_the_host_and_native_leaves_it(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MKL_CBWR", "COMPATIBLE")
    monkeypatch.delenv(numerics.SWITCH, raising=False)
    numerics.pin()
    assert os.environ["MKL_CBWR"] == "AVX2"
    assert numerics.pin_text() == "MKL_CBWR=AVX2 ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2"
    monkeypatch.setenv("MKL_CBWR", "COMPATIBLE")
    monkeypatch.setenv(numerics.SWITCH, "native")
    numerics.pin()
    assert os.environ["MKL_CBWR"] == "COMPATIBLE"
    assert numerics.pin_text() == "native"


def test_pin_warns_when_torch_was_loaded_first(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(numerics.SWITCH, raising=False)
    monkeypatch.setitem(sys.modules, "torch", sys.modules.get("torch", object()))
    monkeypatch.setenv("MKL_CBWR", "AUTO")
    with pytest.warns(RuntimeWarning, match="torch was loaded before the numeric pin"):
        numerics.pin()


def test_path_difference_names_the_parts_that_decide_the_bits() -> None:
    here = {"pin": "P", "cpu_capability": "AVX2", "machine": "x86_64", "cpu": "AMD EPYC"}
    elsewhere = {"cpu": "Intel Xeon", "avx512": "yes", "libc": "glibc 2.39"}
    assert numerics.difference(here, here | elsewhere) is None
    assert numerics.difference(here | {"pin": "native", "cpu_capability": "AVX512"}, here) == (
        "pin native -> P; cpu_capability AVX512 -> AVX2"
    )
    assert numerics.difference(None, here) == (
        "the path was not recorded -> P (AVX2, x86_64, AMD EPYC)"
    )


@pytest.mark.parametrize(
    ("cpuinfo", "expected"),
    [
        ({"flags": "fpu sse2 avx2 fma avx512f avx512dq"}, "yes"),
        ({"flags": "fpu sse2 avx2 fma avx512_vnni"}, "no"),  # a flag that is not AVX-512F
        ({}, "unknown"),
    ],
)
def test_avx512_is_read_off_the_cpu_flags(
    monkeypatch: pytest.MonkeyPatch, cpuinfo: dict[str, str], expected: str
) -> None:
    monkeypatch.setattr(numerics, "_cpuinfo", lambda: cpuinfo)
    assert numerics.avx512() == expected
    assert numerics.path()["avx512"] == expected


@pytest.mark.parametrize(
    ("found", "expected"), [(("glibc", "2.36"), "glibc 2.36"), (("", ""), "unknown")]
)
def test_the_path_records_the_c_library(
    monkeypatch: pytest.MonkeyPatch, found: tuple[str, str], expected: str
) -> None:
    monkeypatch.setattr(numerics.platform, "libc_ver", lambda: found)
    assert numerics.path()["libc"] == expected
