"""The `url` and `module_url` fixtures of the storage tests: a fresh database on every backend,
SQLite always, PostgreSQL where `MINSUB_TEST_POSTGRES_URL` names a server (CI starts one)."""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text

from db.engine import resolve_url


def _postgres_url() -> str | None:
    return os.environ.get("MINSUB_TEST_POSTGRES_URL")


@contextmanager
def _database(backend: str, folder: Path) -> Iterator[str]:
    """The url of a fresh, empty database on `backend` (dropped afterwards on a server)."""
    if backend == "sqlite":
        yield f"sqlite:///{folder / 'contract.db'}"
        return
    base = _postgres_url()
    if not base:
        pytest.skip("MINSUB_TEST_POSTGRES_URL is not set")
    name = f"minsub_test_{uuid.uuid4().hex[:8]}"
    admin = create_engine(resolve_url(base), isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f"CREATE DATABASE {name}"))
    yield base.rsplit("/", 1)[0] + f"/{name}"
    with admin.connect() as conn:
        conn.execute(text(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
    admin.dispose()


@pytest.fixture(params=["sqlite", "postgresql"])
def url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """A fresh database per test."""
    with _database(request.param, tmp_path) as database:
        yield database


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def module_url(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[str]:
    """One database per backend for a whole module, for tests that each write rows of their
    own (a server database takes half a second to create)."""
    with _database(request.param, tmp_path_factory.mktemp("contract")) as database:
        yield database
