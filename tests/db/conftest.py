"""The `url` fixture of the storage tests: a fresh database on every backend, SQLite always,
PostgreSQL where `MINSUB_TEST_POSTGRES_URL` names a server (CI starts one)."""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text

from db.engine import resolve_url


def _postgres_url() -> str | None:
    return os.environ.get("MINSUB_TEST_POSTGRES_URL")


@pytest.fixture(params=["sqlite", "postgresql"])
def url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'contract.db'}"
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
