"""The lock check (scripts/lock.py --check): what it looks at and what it refuses."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def lock():
    spec = importlib.util.spec_from_file_location("lock_script", ROOT / "scripts" / "lock.py")
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    sys.modules["lock_script"] = module
    spec.loader.exec_module(module)
    return module


def test_the_closure_follows_the_extras_and_ignores_other_packages(lock) -> None:
    base, missing = lock.installed_closure(set())
    with_dev, _ = lock.installed_closure({"dev"})
    assert not missing
    assert {"torch", "numpy", "stable-baselines3", "gymnasium"} <= set(base)
    assert "pytest" not in base and "pytest" in with_dev
    assert set(base) < set(with_dev)
    # A package outside the closure is not the project's: a lock without it is still fine.
    pins = lock.read_lock()
    del pins["pluggy"]  # pytest's, only in the dev extra's closure
    assert not any("pluggy" in line for line in lock.problems(pins, set()))
    assert any(line.startswith("pluggy ") for line in lock.problems(pins, {"dev"}))


def test_the_check_refuses_a_version_other_than_the_lock(lock) -> None:
    pins = lock.read_lock()
    assert lock.problems(pins, {"dev"}) == []
    pins["numpy"] = Version("0.0.1")
    found = lock.problems(pins, set())
    assert any(line.startswith("numpy ") and "the lock has 0.0.1" in line for line in found)
    # ... and a pin that no longer satisfies pyproject.toml.
    assert any("does not satisfy" in line and line.startswith("numpy") for line in found)


def test_a_required_package_not_installed_is_reported(lock, monkeypatch) -> None:
    real = lock.metadata.distribution

    def without_torch(name: str):
        if name == "torch":
            raise lock.metadata.PackageNotFoundError(name)
        return real(name)

    monkeypatch.setattr(lock.metadata, "distribution", without_torch)
    assert "torch is required but not installed" in lock.problems(lock.read_lock(), set())
