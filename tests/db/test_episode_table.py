"""`EpisodeTable`, the columnar read of episodes."""

from __future__ import annotations

import numpy as np

from db.repository import EpisodeTable


def table(model_ids: list[int]) -> EpisodeTable:
    n = len(model_ids)
    return EpisodeTable(
        model_ids=np.array(model_ids, dtype=np.int64),
        seed_index=np.arange(n, dtype=np.int64),
        lengths=np.full(n, 10, dtype=np.int64),
        horizons=np.full(n, 10, dtype=np.int64),
        failed=np.zeros(n, dtype=bool),
        returns=np.arange(n, dtype=float),
        costs=[{"a": float(i)} for i in range(n)],
    )


def test_by_model_splits_contiguous_rows_per_model() -> None:
    parts = table([3, 3, 5, 8, 8, 8]).by_model()
    assert list(parts) == [3, 5, 8]
    assert [len(p) for p in parts.values()] == [2, 1, 3]
    assert parts[8].returns.tolist() == [3.0, 4.0, 5.0]
    assert parts[5].costs == [{"a": 2.0}]


def test_by_model_of_no_episodes_is_empty() -> None:
    assert table([]).by_model() == {}
