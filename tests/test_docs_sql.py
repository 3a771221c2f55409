"""Every query in docs/SQL.md runs, read-only, against a finished run and returns rows."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from sqlalchemy import text

from db.engine import make_engine, make_readonly_engine
from db.schema import upgrade
from orchestrator.coordinator import Coordinator, create_run
from tests.support import InlineDispatcher, tiny_config

DOC = Path(__file__).resolve().parent.parent / "docs" / "SQL.md"
QUERIES = re.findall(r"```sql\n(.*?)```", DOC.read_text(), flags=re.S)


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> str:
    folder = tmp_path_factory.mktemp("sqldoc")
    url = f"sqlite:///{folder / 'minsub.db'}"
    engine = make_engine(url)
    upgrade(engine)
    run_id = create_run(engine, tiny_config(iterations=2))
    Coordinator(
        engine, run_id, storage_root=folder, dispatcher=InlineDispatcher(), poll_interval=0
    ).drive()
    return url


def test_the_doc_has_queries() -> None:
    assert len(QUERIES) >= 8


@pytest.mark.parametrize("query", QUERIES, ids=[q.split("\n")[0][:40] for q in QUERIES])
def test_each_documented_query_runs(finished: str, query: str) -> None:
    with make_readonly_engine(finished).connect() as conn:
        rows = conn.execute(text(query.strip().rstrip(";"))).fetchall()
    if "error IS NOT NULL" not in query:  # a clean run has no failed attempt
        assert rows, query
